/* crashpoint: an LD_PRELOAD shim for the crash campaign (board/tests/rig/crash.rs). Test
 * support: built by the test with `cc -shared`, never linked into anything shipped.
 *
 * It wraps fsync(2) and rename(2) (the commit protocol's steps: std's File::sync_all and
 * fs::rename call exactly these libc functions) and
 *   SPHEREFIT_CRASH_LOG=FILE   appends one byte per call to FILE: 'f' fsync, 'r' rename
 *                              (the uninterrupted run's count of each);
 *   SPHEREFIT_CRASH_AT=f:N     sends the process SIGKILL on entering the N-th fsync (r:N:
 *                              the N-th rename), before the call runs: a power cut just
 *                              before that step.
 * Counts are per process, over all threads. */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <fcntl.h>
#include <signal.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <unistd.h>

static atomic_long fsyncs, renames;

static void step(char kind, atomic_long *counter) {
    long n = atomic_fetch_add(counter, 1) + 1;
    const char *log = getenv("SPHEREFIT_CRASH_LOG");
    if (log) {
        int fd = open(log, O_WRONLY | O_CREAT | O_APPEND, 0644);
        if (fd >= 0) {
            (void)!write(fd, &kind, 1);
            close(fd);
        }
    }
    const char *at = getenv("SPHEREFIT_CRASH_AT");
    if (at && at[0] == kind && at[1] == ':' && atol(at + 2) == n) {
        kill(getpid(), SIGKILL);
    }
}

int fsync(int fd) {
    static int (*real)(int);
    if (!real) real = (int (*)(int))dlsym(RTLD_NEXT, "fsync");
    step('f', &fsyncs);
    return real(fd);
}

int rename(const char *from, const char *to) {
    static int (*real)(const char *, const char *);
    if (!real) real = (int (*)(const char *, const char *))dlsym(RTLD_NEXT, "rename");
    step('r', &renames);
    return real(from, to);
}
