#!/usr/bin/env bash
# Runs every cargo-fuzz target for SECONDS each, JOBS at a time, and prints one line per
# target: seconds, executions, executions/s, inputs kept, crashes (issue 15 item 5).
#
#   bash fuzz/run.sh 600 2        # the local campaign: 10 min per target, 2 at a time
#   bash fuzz/run.sh 60 2         # what CI runs (.ci/run's fuzz step, SPHEREFIT_FUZZ_SECONDS)
#   KEEP=1 bash fuzz/run.sh 600   # also merge what the runs found into fuzz/corpus/TARGET
#   TARGETS="exr_hdr png_frame" bash fuzz/run.sh 600 1   # only these targets
#
# Needs nightly and cargo-fuzz (cargo-fuzz 0.13.2 installed here when missing). Built without
# a sanitizer (`-s none`): every target goes through safe Rust only (the project's parsers and
# the png, exr, toml and serde crates), where ASAN finds nothing a panic would not; debug
# assertions are on (`-a`), so an integer overflow is a crash. Each run starts from the kept
# corpus (fuzz/corpus/TARGET), writes new inputs to a scratch directory and, with KEEP=1,
# merges only those that add coverage (-merge=1) into the kept corpus. A crash, a timeout
# (> 10 s for one input) or more than 3 GiB RSS (the readers' image memory budget is 2 GiB)
# fails the script and leaves the input in fuzz/artifacts/TARGET/. KEEP's merge counts edges
# only (-use_cmp=0 -use_counters=0): with libFuzzer's default features a 10-min run of exr_hdr
# kept 3,241 inputs (14 MB); by edges alone the 8 kept corpora are ~3,100 inputs, 0.9 MB. Do not
# `cargo fuzz cmin` corpus/: it renames every input to its hash, and the parsers' unit tests
# read found inputs by name (e.g. corpus/exr_hdr/tile-level-0-16.exr).
#
# What it costs on the 2-core machine (2026-12-25, always with the lead's builds and benches
# running beside it, load average 3-8; the 54-59 min measured before did not reproduce):
#   cargo install cargo-fuzz --version 0.13.2 --locked      1 min 36 s, once
#   cold build (`fuzz build -s none -a`)                    9 min 17 s (load ~5, a fuzzer
#       beside it); 11 min 59 s side by side with the same build at 16 codegen units
#       (11 min 38 s): the default single unit costs nothing measurable, so it stays. The
#       critical path is core -> board (4 min) -> host-tools (1-2 min) -> the 8 targets
#   rebuild after a change to board/                       1 min 48 s
#   8 targets x 60 s, 2 at a time                           4 min 17 s
# so a CI run on a machine that has run it before costs ~4.5 min (nothing changed) to
# ~6 min (the project's crates changed); the very first one ~15-18 min.
set -euo pipefail
cd "$(dirname "$0")"
seconds=${1:?usage: fuzz/run.sh SECONDS [JOBS]}
jobs=${2:-1}
case "$seconds$jobs" in *[!0-9]*) echo "fuzz/run.sh: SECONDS and JOBS are whole numbers" >&2; exit 2;; esac

t_setup=$(date +%s)
rustup toolchain list | grep -q '^nightly' || rustup toolchain install nightly --profile minimal
cargo +nightly fuzz --version >/dev/null 2>&1 || cargo install cargo-fuzz --version 0.13.2 --locked
t_build=$(date +%s)
flags=(-s none -a)
cargo +nightly fuzz build "${flags[@]}"
t_runs=$(date +%s)

logs=$(mktemp -d)
trap 'rm -rf "$logs"' EXIT
run_one() {
  local t=$1 scratch="$logs/$1.new"
  mkdir -p "$scratch" "corpus/$t"
  local status=0 t0
  t0=$(date +%s)
  cargo +nightly fuzz run "${flags[@]}" "$t" "$scratch" "corpus/$t" -- \
    -max_total_time="$seconds" -timeout=10 -rss_limit_mb=3072 -max_len=65536 \
    -print_final_stats=1 >"$logs/$t.log" 2>&1 || status=$?
  echo "$status" >"$logs/$t.status"
  echo $(($(date +%s) - t0)) >"$logs/$t.seconds"
  if [ "${KEEP:-0}" = 1 ] && [ "$status" = 0 ]; then
    cargo +nightly fuzz run "${flags[@]}" "$t" "corpus/$t" "$scratch" -- -merge=1 \
      -use_cmp=0 -use_counters=0 -rss_limit_mb=3072 -max_len=65536 -timeout=10 \
      >"$logs/$t.merge" 2>&1 || true
  fi
}

targets=${TARGETS:-$(cargo +nightly fuzz list)}
running=0
for t in $targets; do
  run_one "$t" &
  running=$((running + 1))
  if [ "$running" -ge "$jobs" ]; then wait -n || true; running=$((running - 1)); fi
done
wait
t_end=$(date +%s)

failed=0
printf '%-14s %8s %12s %10s %8s  %s\n' target seconds executions exec/s kept result
for t in $targets; do
  log="$logs/$t.log"
  runs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo 0)
  secs=$(cat "$logs/$t.seconds")
  kept=$(find "corpus/$t" -type f | wc -l)
  status=$(cat "$logs/$t.status")
  if [ "$status" = 0 ]; then
    result=ok
  else
    failed=1
    result="FAILED (exit $status): $(grep -m1 -E 'ERROR: libFuzzer|panicked at|SUMMARY' "$log" || tail -n 1 "$log")"
    echo "--- $t" >&2
    tail -n 40 "$log" >&2
  fi
  printf '%-14s %8s %12s %10s %8s  %s\n' "$t" "$secs" "$runs" "$((runs / (secs > 0 ? secs : 1)))" "$kept" "$result"
done
echo "fuzz/run.sh: nightly and cargo-fuzz $((t_build - t_setup)) s, build $((t_runs - t_build)) s, runs $((t_end - t_runs)) s"
exit $failed
