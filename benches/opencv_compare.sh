#!/usr/bin/env bash
# Compares `spherefit hdr` with OpenCV's CalibrateDebevec + MergeDebevec in one run:
#   benches/opencv_compare.sh            # memorial accuracy, then the 1080p x 5 timing
#   benches/opencv_compare.sh bench      # timing only
#   benches/opencv_compare.sh memorial [spherefit hdr options...]
# Makes benches/.venv (opencv-python-headless, numpy, openexr) on first use and builds the
# release binary. Needs python3 with venv (Debian: apt-get install python3-venv).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x benches/.venv/bin/python ]; then
    python3 -m venv benches/.venv
fi
# openexr reads spherefit's EXR (OpenCV's reader rejects the extra `valid` channel).
benches/.venv/bin/python -c "import cv2, numpy, OpenEXR" 2>/dev/null ||
    benches/.venv/bin/pip install -q opencv-python-headless numpy openexr
cargo build --release -q -p spherefit-host --bin spherefit
echo "load average: $(cut -d' ' -f1-3 /proc/loadavg) on $(nproc) cores"
if [ $# -eq 0 ]; then
    benches/.venv/bin/python benches/opencv_compare.py memorial
    benches/.venv/bin/python benches/opencv_compare.py bench
else
    benches/.venv/bin/python benches/opencv_compare.py "$@"
fi
