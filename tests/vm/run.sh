#!/usr/bin/env bash
# The VM test: spherefit-rig (release build) on real Linux drivers in a QEMU VM (-accel tcg),
# a Debian 6.1 kernel with
#   * vivid, patched with exposure_auto/exposure_time_absolute (tests/vm/vivid-exposure.patch)
#     as the camera,
#   * gpio-sim (out of tree, irq_sim.c linked in) as the stepper's STEP/DIR/ENABLE/HOME
#     lines, with spherefit-vm-probe playing the home switch from the gpio tracepoints,
#   * the console on ttyS1 (a FIFO pair on the host) and GRBL on ttyS2 (the test kit's GRBL
#     peer with switches, on a host pty),
#   * the recordings copied out over 9p and replayed on the host.
#
# What it asserts (vivid shows a test pattern, not a sphere, so no fit: the fit is checked by
# the replay tests in tests/):
#   capture   - a refused pixel format/size is refused (issue 11 item 6); every frame of a
#               position was exposed after the arm came to rest (item 1, gpio trace vs V4L2
#               timestamps); a [0.01, 0.02, 0.01] bracket is recorded
#   motion    - homing on the simulated switch; a failed homing leaves the driver disabled
#               (item 4) and no recording that refuses the next run (item 5); the driver is
#               disabled at the end of every session (item 4); step timing under a CPU hog
#               (item 10: figures printed; the limits fail the test unless
#               SPHEREFIT_VM_TIMING=0, see the check); GRBL over a UART
#               with switches, hard limits and a work origin (item 11)
#   console   - state=failed carries the reason (item 3); abort, then stale `abort` input
#               typed before the next run opens the tty is discarded (item 8); --resume
#   recording - every session ends `no-material` (exit 3, item 7) with its recording; the
#               host's `spherefit replay` of each recording gives the rig's own output files
#               byte for byte
#
# Builds from Debian packages only (apt); kernel pieces and modules are cached in
# $SPHEREFIT_VM_CACHE (default ~/.cache/spherefit-vm), scratch in target/vm (git-ignored).
# Env: SPHEREFIT_VM_RIG=PATH runs another spherefit-rig binary (e.g. an older build, for
# before/after figures); SPHEREFIT_VM_KEEP_GOING=1 runs every step and reports every check
# instead of stopping at the guest's first failure (what a before/after comparison needs).
set -euo pipefail
cd "$(dirname "$0")/../.."
ROOT=$PWD
T0=$(date +%s)
KEEP_GOING=${SPHEREFIT_VM_KEEP_GOING:-0}
say() { printf '[vm %3ds] %s\n' "$(( $(date +%s) - T0 ))" "$*"; }
export CARGO_INCREMENTAL=0

# --- packages (.ci/setup installs them) ---------------------------------------------------
missing=
command -v qemu-system-x86_64 >/dev/null || missing="$missing qemu-system-x86"
[ -x /bin/busybox ] || missing="$missing busybox-static"
command -v depmod >/dev/null || missing="$missing kmod"
command -v cpio >/dev/null || missing="$missing cpio"
dpkg-query -W -f='${Status}' linux-headers-amd64 2>/dev/null | grep -q 'ok installed' || missing="$missing linux-headers-amd64"
ls /usr/src/linux-source-6.1.tar.xz >/dev/null 2>&1 || missing="$missing linux-source-6.1"
if [ -n "$missing" ]; then
  say "missing:$missing; running .ci/setup"
  bash .ci/setup
fi
KVER=$(dpkg-query -W -f='${Depends}' linux-headers-amd64 | sed -n 's/.*linux-headers-\([0-9][^ ,]*-amd64\).*/\1/p')
[ -n "$KVER" ] || { echo "cannot tell the kernel version from linux-headers-amd64" >&2; exit 1; }

CACHE=${SPHEREFIT_VM_CACHE:-$HOME/.cache/spherefit-vm}
# Bump MODS when the module build below changes.
MODS=1
KEY=$( (cat tests/vm/vivid-exposure.patch; echo "$MODS") | sha256sum | cut -c1-12)
KC=$CACHE/$KVER-$KEY
mkdir -p "$KC"

# --- kernel and modules (cached) --------------------------------------------------------
if [ ! -f "$KC/vmlinuz" ]; then
  say "kernel $KVER"
  rm -rf "$KC/img" && mkdir -p "$KC/img"
  (cd "$KC" && apt-get download -qq "linux-image-$KVER" 2>/dev/null)
  dpkg-deb -x "$KC"/linux-image-"$KVER"_*.deb "$KC/img"
  rm -f "$KC"/linux-image-"$KVER"_*.deb
  cp "$KC/img/boot/vmlinuz-$KVER" "$KC/vmlinuz.tmp" && mv "$KC/vmlinuz.tmp" "$KC/vmlinuz"
fi
if [ ! -f "$KC/vivid.ko" ] || [ ! -f "$KC/gpio-sim.ko" ]; then
  say "out-of-tree vivid (exposure patch) and gpio-sim from linux-source-6.1"
  src=$KC/src && rm -rf "$src" && mkdir -p "$src"
  tar -xJf /usr/src/linux-source-6.1.tar.xz -C "$src" --strip-components=1 --wildcards \
    'linux-source-6.1/drivers/media/test-drivers/vivid/*' 'linux-source-6.1/drivers/gpio/gpio-sim.c' \
    'linux-source-6.1/drivers/gpio/gpiolib.h' 'linux-source-6.1/kernel/irq/irq_sim.c'
  viv=$src/drivers/media/test-drivers/vivid
  patch -d "$viv" -p1 -s < tests/vm/vivid-exposure.patch
  sed -i 's/obj-$(CONFIG_VIDEO_VIVID) += vivid.o/obj-m += vivid.o/' "$viv/Makefile"
  gs=$src/gpio-sim && mkdir -p "$gs"
  cp "$src/drivers/gpio/gpio-sim.c" "$gs/gpio-sim-main.c"
  cp "$src/drivers/gpio/gpiolib.h" "$src/kernel/irq/irq_sim.c" "$gs/"
  # Debian's 6.1 does not export irq_to_desc; generic_handle_irq is the exported way in.
  sed -i 's/handle_simple_irq(irq_to_desc(irqnum));/generic_handle_irq(irqnum);/' "$gs/irq_sim.c"
  printf 'obj-m += gpio-sim.o\ngpio-sim-y := gpio-sim-main.o irq_sim.o\n' > "$gs/Makefile"
  make -s -C "/usr/src/linux-headers-$KVER" M="$viv" modules -j2 >/dev/null
  make -s -C "/usr/src/linux-headers-$KVER" M="$gs" modules -j2 >/dev/null
  cp "$viv/vivid.ko" "$gs/gpio-sim.ko" "$KC/"
  rm -rf "$src"
fi

# --- binaries ---------------------------------------------------------------------------
say "cargo build (release rig + probe, spherefit)"
cargo build --release --locked -q -p spherefit-board --bin spherefit-rig -p spherefit-testkit --bin spherefit-vm-probe
cargo build --locked -q -p spherefit-host --bin spherefit
RIG=${SPHEREFIT_VM_RIG:-target/release/spherefit-rig}
PROBE=target/release/spherefit-vm-probe
SPHEREFIT=target/debug/spherefit

# --- initramfs --------------------------------------------------------------------------
W=$ROOT/target/vm
rm -rf "$W" && mkdir -p "$W/root" "$W/share"
R=$W/root
mkdir -p "$R"/{bin,sbin,lib,lib64,dev,proc,sys,tmp,mnt/host,etc/spherefit,lib/modules}
cp /bin/busybox "$R/bin/busybox"
objcopy --strip-debug "$RIG" "$R/bin/spherefit-rig"
objcopy --strip-debug "$PROBE" "$R/bin/spherefit-vm-probe"
for lib in $(ldd "$RIG" "$PROBE" | awk '/=>/ {print $3} /ld-linux/ {print $1}' | sort -u); do
  mkdir -p "$R$(dirname "$lib")" && cp -L "$lib" "$R$lib"
done
# Module closure from the image's modules.dep, in load order.
MODROOT=$KC/img/lib/modules/$KVER
[ -f "$MODROOT/modules.dep" ] || depmod -b "$KC/img" "$KVER"
want="kernel/fs/configfs/configfs.ko kernel/net/9p/9pnet_virtio.ko kernel/fs/9p/9p.ko kernel/drivers/virtio/virtio_pci.ko kernel/drivers/media/test-drivers/vivid/vivid.ko"
order=()
add() {
  local m=$1 d
  for d in $(grep -E "^$m(\.xz)?:" "$MODROOT/modules.dep" | cut -d: -f2); do add "${d%.xz}"; done
  case " ${order[*]-} " in *" $m "*) ;; *) order+=("$m") ;; esac
}
for m in $want; do add "$m"; done
: > "$R/modules.order"
for m in "${order[@]}"; do
  name=$(basename "$m")
  if [ "$name" = vivid.ko ]; then cp "$KC/vivid.ko" "$R/lib/modules/"; else
    src=$MODROOT/$m; [ -f "$src" ] || src=$src.xz
    case "$src" in *.xz) xz -dc "$src" > "$R/lib/modules/$name" ;; *) cp "$src" "$R/lib/modules/$name" ;; esac
  fi
  echo "$name" >> "$R/modules.order"
done
cp "$KC/gpio-sim.ko" "$R/lib/modules/"
echo gpio-sim.ko >> "$R/modules.order"
cp tests/vm/init.sh "$R/init" && chmod +x "$R/init"
cp tests/vm/guest.sh tests/vm/*.toml "$W/share/"
(cd "$R" && find . | cpio -o -H newc --quiet | gzip -1) > "$W/initramfs.gz"

# --- host side: GRBL peer, console FIFOs ------------------------------------------------
"$PROBE" grbl-peer --path-file "$W/grbl.pty" --log "$W/share/grbl-peer.log" &
PEER=$!
QEMU=
CAT=
cleanup() {
  local p
  for p in "$PEER" "$QEMU" "$CAT"; do [ -z "$p" ] || kill "$p" 2>/dev/null || true; done
}
trap cleanup EXIT
for _ in $(seq 50); do [ -s "$W/grbl.pty" ] && break; sleep 0.1; done
mkfifo "$W/con.in" "$W/con.out"

say "boot (tcg)"
qemu-system-x86_64 -accel tcg -m 1024 -smp 2 -nographic -no-reboot \
  -kernel "$KC/vmlinuz" -initrd "$W/initramfs.gz" \
  -append "console=ttyS0 quiet panic=-1 8250.nr_uarts=4" \
  -serial "file:$W/kernel.log" -chardev "pipe,id=con,path=$W/con" -serial chardev:con \
  -chardev "serial,id=grbl,path=$(cat "$W/grbl.pty")" -serial chardev:grbl \
  -virtfs "local,path=$W/share,mount_tag=host,security_model=none,id=host" \
  -monitor none >/dev/null 2>&1 &
QEMU=$!
exec 3<>"$W/con.in"
cat "$W/con.out" > "$W/console.log" &
CAT=$!

# The guest's report so far, then exit 1: what fail-fast prints.
guest_failed() { # WHY
  echo "FAIL: $1" >&2
  echo "--- results" >&2; cat "$W/share/results" >&2 2>/dev/null
  echo "--- guest.log (tail)" >&2; tail -30 "$W/share/guest.log" >&2 2>/dev/null
  echo "--- console.log (tail)" >&2; tail -10 "$W/console.log" >&2 2>/dev/null
  echo "--- kernel.log (tail)" >&2; tail -20 "$W/kernel.log" >&2 2>/dev/null
  exit 1
}
# The console script: the guest leaves markers in share/progress where an operator would
# type. Waiting stops at once when the guest reports a failure (unless KEEP_GOING) or the
# VM is gone. Prints which of the (FILE PATTERN) pairs matched first.
first_of() { # SECONDS FILE PATTERN [FILE PATTERN]
  local t=$1 i j; shift
  for i in $(seq $(( t * 10 ))); do
    for j in 1 3; do
      [ -n "${!j:-}" ] || continue
      local k=$((j + 1))
      if grep -q -- "${!k}" "${!j}" 2>/dev/null; then echo "${!k}"; return 0; fi
    done
    [ "$KEEP_GOING" = 1 ] || ! grep -q '^FAIL' "$W/share/results" 2>/dev/null || guest_failed "the guest reported a failure"
    kill -0 "$QEMU" 2>/dev/null || guest_failed "the VM stopped while waiting for '$3' in $2"
    sleep 0.1
  done
  guest_failed "no '$3' in $2 within $t s"
}
first_of 300 "$W/share/progress" "abort-session-up" >/dev/null
# Abort once the first position is committed (unless the session ended without one).
seen=$(first_of 300 "$W/console.log" "event=committed" "$W/share/progress" "stale-window") || exit 1
[ "$seen" != "event=committed" ] || printf 'abort\r\n' >&3
first_of 120 "$W/share/progress" "stale-window" >/dev/null
# Typed while no session runs: the next one must discard it.
printf 'abort\r\nrt\r\n' >&3
touch "$W/share/stale-sent"
first_of 900 "$W/share/progress" "guest-done" >/dev/null
wait "$QEMU" || true
QEMU=
say "VM done"
cp "$W/console.log" "$W/share/console.log"

# --- checks -----------------------------------------------------------------------------
fail=0
check() { if "$@"; then echo "PASS: ${CHECK:-$*}"; else echo "FAIL: ${CHECK:-$*}"; fail=1; fi; }
S=$W/share
cat "$S/results" 2>/dev/null || { echo "FAIL: no results from the guest" >&2; tail -40 "$W/kernel.log" >&2; exit 1; }
grep -q '^FAIL' "$S/results" && fail=1
# vivid stamps a frame with the time it generated it plus 0.9 frame periods
# (drivers/media/test-drivers/vivid/vivid-kthread-cap.c, cap_frame_eof_offset); the
# interval is what the camera probe measured.
interval_us=$(sed -n 's/^camera summary interval_us=\([0-9]*\).*/\1/p' "$S/camera.log")
[ -n "$interval_us" ] || { echo "FAIL: no frame interval in camera.log" >&2; exit 1; }
grep '^camera summary' "$S/camera.log"
probe() {
  "$PROBE" analyse --log "$S/trace.log" --base "$(cat "$S/gpio-base")" --step 0 --enable 2 \
    --stamp-offset-us $(( interval_us * 9 / 10 )) "$@"
}
CHECK="item 4: failed homing leaves the driver disabled" check probe --session homing-fails --settle-ms 0 --cruise-steps-per-s 400
CHECK="items 1, 4: gpio session (CPU hog), aborted: frames after rest, driver parked" \
  check probe --session gpio-abort --settle-ms 200 --cruise-steps-per-s 400 --recording "$S/gpio/recording"
CHECK="items 1, 4: resumed gpio session (CPU hog): frames after rest, driver parked" \
  check probe --session gpio-resume --settle-ms 200 --cruise-steps-per-s 400 --recording "$S/gpio/recording"
# Item 10, step timing at cruise in the resumed session's four moves under the hog: a stall
# under 20 ms, the median |interval − nominal| at most 150 µs, cruise at 0.6 of the
# configured rate or better (the issue's old rig: half the rate, 100 ms stalls). The median
# is what tells the fix from a plain relative `thread::sleep` without SCHED_FIFO (the old
# stepping): on an idle host that mutation ran at 0.749 of the rate, worst stall 8.7 ms, inside
# the other two limits, but its median interval was 588 µs off, against 2 µs for the fix. Under TCG the guest's
# clock is the host's, and a spinning vCPU competes for the host's CPUs: a host busy with
# other work shows as guest stalls the rig cannot prevent. On a 2-core host at load 6-10
# (SCHED_FIFO in the guest) six runs of the same build gave cruise at 0.40-0.86 of the rate,
# median 8-3934 µs off, worst stall 5.5-15 ms (without the guest hog: median 13 µs off). On
# the same host with nothing else running (as CI runs it), two runs gave cruise at 0.985 and
# 0.975 of the rate, median 2 µs off, worst stall 1.8 and 1.5 ms: the limits hold with a wide
# margin. So they fail the test by default; SPHEREFIT_VM_TIMING=0 (a host busy with other
# work) makes a breach a warning, and the figures are the record.
if probe --session gpio-resume --settle-ms 200 --cruise-steps-per-s 400 \
  --max-median-jitter-us 150 --max-stall-us 20000 --min-rate-ratio 0.6 > "$W/timing.log" 2>&1; then
  echo "PASS: item 10: step timing under the CPU hog within the limits"
elif [ "${SPHEREFIT_VM_TIMING:-1}" = 1 ]; then
  echo "FAIL: item 10: step timing under the CPU hog"; fail=1
else
  echo "WARN: item 10: step timing under the CPU hog outside the limits (SPHEREFIT_VM_TIMING=0: a warning on a busy host)"
fi
grep -E 'cruise_|FAIL' "$W/timing.log" || true
# The console's sessions, one per `event=hello`: homing-fails, gpio-abort, gpio-resume, grbl.
awk '/event=hello/ { n++ } n == 1' "$S/console.log" > "$W/console-homing.log"
CHECK="item 3: the console's state=failed line carries the reason" \
  check grep -q 'state=failed .*error="homing the arm: home switch not found' "$W/console-homing.log"
awk '/event=hello/ { n++ } n == 3' "$S/console.log" > "$W/console-resume.log"
CHECK="item 8: the stale 'abort' and 'rt' typed between sessions did not act on the resumed one" \
  check bash -c "grep -q 'state=no-material' '$W/console-resume.log' && ! grep -qE 'state=aborted|unknown command' '$W/console-resume.log'"
for out in gpio grbl; do
  rm -rf "$W/replay-$out"
  "$SPHEREFIT" replay "$S/$out/recording" --out "$W/replay-$out" > "$W/replay-$out.log" 2>&1 || { echo "FAIL: replay $out"; cat "$W/replay-$out.log"; fail=1; continue; }
  same=1
  for f in $(cd "$S/$out" && find . -type f ! -path './recording/*' | sort); do
    cmp -s "$S/$out/$f" "$W/replay-$out/$f" || { echo "  differs: $out/$f"; same=0; }
  done
  n=$(cd "$S/$out" && find . -type f ! -path './recording/*' | wc -l)
  CHECK="replay of the $out recording = the rig's $n output files, byte for byte" check test "$same" = 1 -a "$n" -gt 0
done
say "wall time $(( $(date +%s) - T0 )) s"
exit $fail
