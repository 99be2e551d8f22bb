#!/usr/bin/env bash
# The long crash campaign (issue 15 item 3): spherefit-rig killed with SIGKILL at every
# fsync and every rename of an uninterrupted session (the LD_PRELOAD shim
# tests/kit/shim/crashpoint.c) and at random
# moments, each followed by --resume; prints the figures (trials, positions committed when
# killed, positions lost, frames changed, material.json identical). CI runs the short
# campaign (10 trials) as part of `cargo test`; this runs the test with more.
#
#   bash tests/crash/campaign.sh          # every fsync + every rename + 20 random (≥ 100)
#   bash tests/crash/campaign.sh 150      # 150 trials: 2/3 at spread steps, 1/3 random
set -euo pipefail
cd "$(dirname "$0")/../.."
trials=${1:-all}
log=$(mktemp)
status=0
SPHEREFIT_CRASH_TRIALS=$trials cargo test --locked -p spherefit-board --test rig \
  crash::crash_campaign -- --nocapture --test-threads=1 >"$log" 2>&1 || status=$?
grep -E '^(crash campaign|uninterrupted run|positions committed|resumed to completion|killed at the first|test result|[0-9]+ of [0-9]+ trials failed|trial-)' "$log" || tail -30 "$log"
rm -f "$log"
exit $status
