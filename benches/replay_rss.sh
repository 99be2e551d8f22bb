#!/usr/bin/env bash
# Peak RSS of `spherefit replay` against issue 12 item 1's bound, 2 × observation bytes +
# 32 MiB, on synthetic `stripes` recordings (1280×960) with 7, 14 and 28 lights:
#   benches/replay_rss.sh                  # 7 14 28 lights, --materials auto
#   LIGHTS="7 14" MATERIALS=2 benches/replay_rss.sh
#   BASE_BIN=/path/to/older/spherefit benches/replay_rss.sh   # also runs an older build
#                                                             # on the same recordings
# Per case: peak RSS (GNU time's "Maximum resident set size"), the observations the fit
# keeps (points × lights × 13 B, as replay prints them), the bound, RSS / bound, what the
# pipeline keeps of the frames, wall time and wall time per light. Builds the release
# binary once; recordings go to $WORK (default: a temporary directory, removed at the end).
# Replays run one at a time under `nice -n 5`; 28 lights takes a few minutes.
set -euo pipefail
cd "$(dirname "$0")/.."
LIGHTS=${LIGHTS:-"7 14 28"}
MATERIALS=${MATERIALS:-auto}
if [ ! -x /usr/bin/time ]; then
    echo "installing GNU time (/usr/bin/time) for peak RSS" >&2
    if [ "$(id -u)" = 0 ]; then apt-get install -y -q time >&2; else sudo apt-get install -y -q time >&2; fi
fi
cargo build --release -q -p spherefit-host --bin spherefit
BIN=$PWD/target/release/spherefit
if [ -z "${WORK:-}" ]; then
    WORK=$(mktemp -d)
    trap 'rm -rf "$WORK"' EXIT
fi
echo "load average: $(cut -d' ' -f1-3 /proc/loadavg) on $(nproc) cores; --materials $MATERIALS"

# replay BIN REC OUT -> "rss_kib wall_s obs_bytes frames_bytes"
replay() {
    local bin=$1 rec=$2 out=$3
    /usr/bin/time -v -o "$out.time" nice -n 5 "$bin" replay "$rec" --out "$out" \
        --materials "$MATERIALS" >"$out.log" 2>&1 || {
        echo "replay failed, see $out.log" >&2
        tail -5 "$out.log" >&2
        exit 1
    }
    local rss wall obs frames
    rss=$(awk -F': ' '/Maximum resident set size/ {print $2}' "$out.time")
    wall=$(awk -F': ' '/Elapsed \(wall clock\)/ {print $2}' "$out.time" |
        awk -F: '{ s = 0; for (i = 1; i <= NF; i++) s = s * 60 + $i; print s }')
    # "kept for the lights: observations N B (...), frames M B (...)"; absent in older builds.
    obs=$(sed -n 's/^kept for the lights: observations \([0-9]*\) B.*/\1/p' "$out.log")
    frames=$(sed -n 's/^kept for the lights: .*frames \([0-9]*\) B.*/\1/p' "$out.log")
    echo "$rss $wall ${obs:-?} ${frames:-?}"
}

mib() { awk -v b="$1" 'BEGIN { printf "%.1f", b / 1048576 }'; }

printf '%6s %10s %10s %10s %6s %10s %8s %9s' lights "RSS MiB" "obs MiB" "bound MiB" "/bound" "frames MiB" "wall s" "s/light"
[ -n "${BASE_BIN:-}" ] && printf ' %12s %7s' "base RSS MiB" "new/base"
echo
for n in $LIGHTS; do
    rec=$WORK/stripes-$n
    if [ ! -f "$rec/manifest.json" ]; then
        nice -n 5 "$BIN" synth --scene stripes --lights "$n" --out "$rec" >/dev/null
    fi
    read -r rss wall obs frames < <(replay "$BIN" "$rec" "$WORK/out-$n")
    if [ "$obs" = "?" ]; then
        echo "replay did not print its observation bytes" >&2
        exit 1
    fi
    rss_b=$((rss * 1024))
    bound=$((2 * obs + 32 * 1048576))
    printf '%6s %10s %10s %10s %6s %10s %8s %9s' "$n" "$(mib $rss_b)" "$(mib "$obs")" "$(mib $bound)" \
        "$(awk -v a=$rss_b -v b=$bound 'BEGIN { printf "%.2f", a / b }')" "$(mib "$frames")" \
        "$wall" "$(awk -v w="$wall" -v n="$n" 'BEGIN { printf "%.2f", w / n }')"
    if [ -n "${BASE_BIN:-}" ]; then
        read -r brss _ _ _ < <(replay "$BASE_BIN" "$rec" "$WORK/base-$n")
        printf ' %12s %7s' "$(mib $((brss * 1024)))" "$(awk -v a="$rss" -v b="$brss" 'BEGIN { printf "%.2f", a / b }')"
    fi
    echo
done
