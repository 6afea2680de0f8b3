#!/usr/bin/env bash
# The main job (README): 17 emulated nodes worn by a virtual performer who follows the
# calibration prompts; the acquisition service polls them; the calibration tool binds nodes to
# segments and hands the result to the service; the live viewer shows the skeleton at 30 Hz and
# the recorder writes BVH, CSV and a raw log. Ctrl-C (or DEMO_SECONDS) stops everything cleanly.
set -euo pipefail
cd "$(dirname "$0")/.."

cargo build --release --locked --bins
bin=target/release
seconds=${DEMO_SECONDS:-0}           # 0: until Ctrl-C
out=${DEMO_OUT:-demo-output}
view=${DEMO_VIEW:-127.0.0.1:8080}
mkdir -p "$out"
pids=()
stopping=0
cleanup() {
    [ "$stopping" = 1 ] && return
    stopping=1
    echo
    echo "demo: stopping..."
    # Reverse order: clients first, then the service, then the nodes.
    for ((i=${#pids[@]}-1; i>=0; i--)); do kill -INT "${pids[$i]}" 2>/dev/null || true; done
    wait 2>/dev/null || true
    echo "demo: stopped. Recordings in $out/"
}
trap cleanup EXIT INT TERM

"$bin/flextrack-sim" --nodes 17 --follow-prompts --motion walk-path:60,crouch,turn:120,sit,jump --quiet --truth "$out/truth.json" &
pids+=($!)
"$bin/flextrack-service" --log-every 10 &
pids+=($!)
"$bin/flextrack-view" --listen "$view" &
pids+=($!)
sleep 1.5
height=$(sed -n 's/.*"body_height_m": *\([0-9.]*\).*/\1/p' "$out/truth.json")
"$bin/flextrack-calib" run --auto --height "$height" --out "$out/calibration.json"
"$bin/flextrack-record" --bvh "$out/session.bvh" --bvh-rate 120 --csv "$out/nodes.csv" --raw "$out/session.raw" --quiet &
pids+=($!)
echo
echo "demo: the skeleton is live at http://$view/ (30 Hz), recording to $out/"
echo "demo: more clients: $bin/flextrack-dump stats | $bin/flextrack-vmc --target 127.0.0.1:39539"
if [ "$seconds" != 0 ]; then
    sleep "$seconds"
else
    echo "demo: Ctrl-C stops everything"
    wait "${pids[0]}"
fi
