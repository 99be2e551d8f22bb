set -u
S=/mnt/host
PROBE=/bin/spherefit-vm-probe
TR=/sys/kernel/tracing
echo mono > "$TR/trace_clock"
echo 8192 > "$TR/buffer_size_kb"
echo 1 > "$TR/events/v4l2/enable" 2>/dev/null || echo "no v4l2 events"
ls $TR/events/ | tr '\n' ' '; echo
ls $TR/events/v4l2 $TR/events/vb2 2>/dev/null | tr '\n' ' '; echo
for ev in $TR/events/vb2/enable; do [ -e $ev ] && echo 1 > $ev; done
echo "--- idle"
$PROBE camera --device /dev/video0 --width 320 --height 180 --frames 8 --exposure-units 100,200,100,100,200 > $S/cam-idle.log 2>&1
cat $TR/trace > $S/trace-idle.log; echo > $TR/trace
echo "--- hog"
(while :; do :; done) & H1=$!
(while :; do :; done) & H2=$!
$PROBE camera --device /dev/video0 --width 320 --height 180 --frames 8 --exposure-units 100,200,100,100,200 > $S/cam-hog.log 2>&1
kill $H1 $H2
cat $TR/trace > $S/trace-hog.log
echo done
