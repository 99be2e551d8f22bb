#!/usr/bin/env bash
# Runs every cargo-fuzz target for SECONDS each, JOBS at a time, and prints one line per
# target: seconds, executions, executions/s, inputs kept, crashes (issue 15 item 5).
#
#   bash fuzz/run.sh 600 2        # the local campaign: 10 min per target, 2 at a time
#   bash fuzz/run.sh 30           # what CI runs (.ci/run's fuzz step)
#   KEEP=1 bash fuzz/run.sh 600   # also merge what the runs found into fuzz/corpus/TARGET
#
# Needs nightly and cargo-fuzz (installed here when missing). Built without a sanitizer
# (`-s none`): every target goes through safe Rust only (the project's parsers and the png,
# exr, toml and serde crates), where ASAN finds nothing a panic would not, and its build took
# 54 min cold on this 2-core machine; debug assertions are on (`-a`), so an integer overflow
# is a crash. Each run starts from the kept corpus (fuzz/corpus/TARGET), writes new inputs to
# a scratch directory and, with KEEP=1, merges only those that add coverage (-merge=1) into
# the kept corpus. A crash, a timeout (> 10 s for one input) or more than 2 GiB RSS fails the
# script and leaves the input in fuzz/artifacts/TARGET/.
set -euo pipefail
cd "$(dirname "$0")"
seconds=${1:?usage: fuzz/run.sh SECONDS [JOBS]}
jobs=${2:-1}
case "$seconds$jobs" in *[!0-9]*) echo "fuzz/run.sh: SECONDS and JOBS are whole numbers" >&2; exit 2;; esac

rustup toolchain list | grep -q '^nightly' || rustup toolchain install nightly --profile minimal
cargo +nightly fuzz --version >/dev/null 2>&1 || cargo install cargo-fuzz --locked
flags=(-s none -a)
cargo +nightly fuzz build "${flags[@]}"

logs=$(mktemp -d)
trap 'rm -rf "$logs"' EXIT
run_one() {
  local t=$1 scratch="$logs/$1.new"
  mkdir -p "$scratch" "corpus/$t"
  local status=0 t0
  t0=$(date +%s)
  cargo +nightly fuzz run "${flags[@]}" "$t" "$scratch" "corpus/$t" -- \
    -max_total_time="$seconds" -timeout=10 -rss_limit_mb=2048 -max_len=65536 \
    -print_final_stats=1 >"$logs/$t.log" 2>&1 || status=$?
  echo "$status" >"$logs/$t.status"
  echo $(($(date +%s) - t0)) >"$logs/$t.seconds"
  if [ "${KEEP:-0}" = 1 ] && [ "$status" = 0 ]; then
    cargo +nightly fuzz run "${flags[@]}" "$t" "corpus/$t" "$scratch" -- -merge=1 \
      >"$logs/$t.merge" 2>&1 || true
  fi
}

targets=$(cargo +nightly fuzz list)
running=0
for t in $targets; do
  run_one "$t" &
  running=$((running + 1))
  if [ "$running" -ge "$jobs" ]; then wait -n || true; running=$((running - 1)); fi
done
wait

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
exit $failed
