#!/usr/bin/env bash
# Compares `spherefit hdr` with OpenCV's CalibrateDebevec + MergeDebevec in one run:
#   benches/opencv_compare.sh            # memorial accuracy, then the 1080p x 5 timing
#   benches/opencv_compare.sh bench      # timing only
#   benches/opencv_compare.sh memorial [spherefit hdr options...]
# Builds the release binary; opencv_compare.py makes or completes the shared benches/.venv
# (opencv-python-headless, numpy, openexr) through benches/benchvenv.py, as the other bench
# scripts do, so whichever script runs first, each finds what it imports. Needs python3
# with venv (Debian: apt-get install python3-venv).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p spherefit-host --bin spherefit
echo "load average: $(cut -d' ' -f1-3 /proc/loadavg) on $(nproc) cores"
if [ $# -eq 0 ]; then
    python3 benches/opencv_compare.py memorial
    python3 benches/opencv_compare.py bench
else
    python3 benches/opencv_compare.py "$@"
fi
