#!/usr/bin/env bash
# The main job (README): 17 emulated nodes worn by a virtual performer who follows the
# calibration prompts; the acquisition service polls them; the calibration tool binds nodes to
# segments and hands the result to the service; a client prints what is published.
# Ctrl-C stops everything.
set -euo pipefail
cd "$(dirname "$0")/.."

cargo build --release --locked -p flextrack-sim -p flextrack-service -p flextrack-dump -p flextrack-calib
bin=target/release
seconds=${DEMO_SECONDS:-60}
work=$(mktemp -d)
pids=()
cleanup() {
    for p in "${pids[@]}"; do kill -INT "$p" 2>/dev/null || true; done
    wait 2>/dev/null || true
}
trap cleanup EXIT INT TERM

"$bin/flextrack-sim" --nodes 17 --follow-prompts --quiet --duration "$seconds" --truth "$work/truth.json" &
pids+=($!)
"$bin/flextrack-service" --log-every 10 &
pids+=($!)
sleep 1.5
height=$(sed -n 's/.*"body_height_m": *\([0-9.]*\).*/\1/p' "$work/truth.json")
"$bin/flextrack-calib" run --auto --height "$height" --out "$work/calibration.json"
echo "demo: calibration in $work/calibration.json; first skeleton frame:"
"$bin/flextrack-dump" skeleton --count 1
sleep 1
echo "demo: statistics:"
"$bin/flextrack-dump" stats --count 1
echo "demo: running for ${seconds} s; try: $bin/flextrack-dump skeleton --format json | head"
wait "${pids[0]}"
