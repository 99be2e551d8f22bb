# Runs inside the VM (tests/vm/init.sh), share mounted at /mnt/host. Leaves results, the gpio
# trace and the session outputs in the share; markers in `progress` pace the host's console.
set -u
S=/mnt/host
P=$S/progress
R=$S/results
: > "$P"; : > "$R"
note() { echo "$*" >> "$P"; }
result() { echo "$*" >> "$R"; }
expect() { # NAME WANT GOT
  if [ "$2" = "$3" ]; then result "PASS: $1"; else result "FAIL: $1 (exit $3, want $2)"; fi
}
RIG=/bin/spherefit-rig
PROBE=/bin/spherefit-vm-probe

# The console tty stays open between sessions (as a getty or a second program would hold
# it), so input typed between sessions waits in it: issue 11 item 8.
stty -F /dev/ttyS1 115200 raw -echo
exec 7<>/dev/ttyS1

# gpio-sim: one bank, lines named as the config asks.
G=/sys/kernel/config/gpio-sim/rig
mkdir "$G" "$G/gpio-bank0"
echo 4 > "$G/gpio-bank0/num_lines"
echo rig-sim > "$G/gpio-bank0/label"
i=0
for n in step dir enable home; do mkdir "$G/gpio-bank0/line$i"; echo "$n" > "$G/gpio-bank0/line$i/name"; i=$((i + 1)); done
echo 1 > "$G/live"
DEV=$(cat "$G/dev_name"); CHIP=$(cat "$G/gpio-bank0/chip_name")
for c in /sys/class/gpio/gpiochip*; do [ "$(cat "$c/label")" = rig-sim ] && BASE=$(cat "$c/base"); done
echo "$BASE" > "$S/gpio-base"
PULL=/sys/devices/platform/$DEV/$CHIP/sim_gpio3/pull
ls -l /dev/video0 /dev/gpiochip* /dev/ttyS1 /dev/ttyS2

TR=/sys/kernel/tracing
echo mono > "$TR/trace_clock"
echo 8192 > "$TR/buffer_size_kb"
echo 1 > "$TR/events/gpio/gpio_value/enable"
# Every buffer the rig dequeues: its stamp and when (frames dropped per move, item 1).
echo 1 > "$TR/events/v4l2/v4l2_dqbuf/enable"
: > /tmp/trace.log
PLAYER=
player() { # NAME [--never]: a fresh switch player and a session marker
  $PROBE switch --base "$BASE" --step 0 --dir 1 --home-pull "$PULL" --at -30 --log "/tmp/trace-$1.log" ${2:-} &
  PLAYER=$!
  sleep 1
  echo "session $1" > "$TR/trace_marker"
}
player_stop() {
  echo spherefit-probe-stop > "$TR/trace_marker"
  wait "$PLAYER"
  cat /tmp/trace-*.log >> /tmp/trace.log; rm -f /tmp/trace-*.log
}

# The camera as the rig sees it: frame interval, stamps against the dequeue, levels per
# exposure (the measurements the frame gate's rules rest on: board/src/device/camera/gate.rs).
$PROBE camera --device /dev/video0 --width 320 --height 180 --frames 4 --exposure-units 100,200 > "$S/camera.log" 2>&1 \
  && result "PASS: camera measured: $(tail -1 "$S/camera.log")" || result "FAIL: camera probe: $(tail -3 "$S/camera.log")"

# Item 6: a format or size the driver cannot give is refused, not replaced.
sed 's/^pixel_format = .*/pixel_format = "MJPG"/' "$S/gpio.toml" > /tmp/mjpg.toml
$RIG --config /tmp/mjpg.toml --out /tmp/fmt 2> /tmp/fmt.err; expect "item 6: MJPG refused" 1 $?
grep -q "cannot give the configured format" /tmp/fmt.err && result "PASS: item 6: the error names it: $(cat /tmp/fmt.err)" || result "FAIL: item 6 message: $(cat /tmp/fmt.err)"
sed 's/^width = .*/width = 1000/; s/^height = .*/height = 600/' "$S/gpio.toml" > /tmp/size.toml
$RIG --config /tmp/size.toml --out /tmp/fmt 2> /tmp/fmt.err; expect "item 6: 1000x600 refused" 1 $?

# Item 2: a one-exposure 8-bit bracket fails before homing.
sed 's/^exposures_s = .*/exposures_s = [0.01]/' "$S/gpio.toml" > /tmp/one.toml
$RIG --config /tmp/one.toml --out /tmp/one 2> /tmp/one.err; expect "item 2: one-exposure bracket refused" 1 $?
grep -q "session.exposures_s" /tmp/one.err && result "PASS: item 2: $(cat /tmp/one.err)" || result "FAIL: item 2 message: $(cat /tmp/one.err)"

# Items 3, 4, 5: homing fails (the switch never closes within home_travel).
sed 's/^home_travel = .*/home_travel = 3.0/' "$S/gpio.toml" > /tmp/nohome.toml
player homing-fails --never
$RIG --config /tmp/nohome.toml 2> /tmp/nohome.err; expect "item 4/5: failed homing exits 1" 1 $?
player_stop
cat /tmp/nohome.err
if [ -e /tmp/gpio/recording/manifest.json ]; then result "FAIL: item 5: failed homing left a recording"; else result "PASS: item 5: no recording after a failed homing"; fi

# Items 1, 4, 8, 10: the GPIO session under a CPU hog (one spinning shell per vCPU, through
# both sessions), aborted after the first commit, then resumed. The resumed session's four
# cruise moves are where item 10's step timing is measured (the aborted one has only homing
# and the first, short move).
(while :; do :; done) & HOG1=$!
(while :; do :; done) & HOG2=$!
player gpio-abort
note abort-session-up
$RIG --config "$S/gpio.toml"; expect "abort ends cleanly (exit 0)" 0 $?
player_stop
grep -o '"reported"' /tmp/gpio/recording/manifest.json | wc -l > "$S/gpio-committed-before-resume"
note stale-window
while [ ! -e "$S/stale-sent" ]; do sleep 0.2; done
sleep 1
note resume-session-up
player gpio-resume
$RIG --config "$S/gpio.toml" --resume; rc=$?
player_stop
kill $HOG1 $HOG2
note "resume exit $rc"
expect "item 7: resumed session ends no-material (exit 3)" 3 $rc

# Item 11: GRBL with switches over ttyS2. Without a work origin the plan is refused before
# anything moves; with one it runs.
grep -v '^work_origin' "$S/grbl.toml" > /tmp/grbl-noorigin.toml
$RIG --config /tmp/grbl-noorigin.toml --out /tmp/grbl-refused 2> /tmp/grbl.err; expect "item 11: plan outside the travel refused" 1 $?
grep -q "outside the usable travel" /tmp/grbl.err && result "PASS: item 11: $(cat /tmp/grbl.err)" || result "FAIL: item 11 message: $(cat /tmp/grbl.err)"
$RIG --config "$S/grbl.toml"; expect "item 11: GRBL session with a work origin (exit 3: no-material)" 3 $?

cp /tmp/trace.log "$S/trace.log"
cp -r /tmp/gpio /tmp/grbl "$S/"
note guest-done
