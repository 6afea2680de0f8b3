#!/usr/bin/env bash
# The main job (README): 17 emulated nodes worn by a virtual performer who goes through the
# calibration poses and then walks, the acquisition service polling them, and a client printing
# what the service publishes. Ctrl-C stops everything.
set -euo pipefail
cd "$(dirname "$0")/.."

cargo build --release --locked -p flextrack-sim -p flextrack-service -p flextrack-dump
bin=target/release
seconds=${DEMO_SECONDS:-30}
pids=()
cleanup() {
    for p in "${pids[@]}"; do kill -INT "$p" 2>/dev/null || true; done
    wait 2>/dev/null || true
}
trap cleanup EXIT INT TERM

"$bin/flextrack-sim" --nodes 17 --motion calibrate --quiet --duration "$seconds" &
pids+=($!)
"$bin/flextrack-service" --log-every 5 &
pids+=($!)
sleep 2
echo "demo: first node samples (CSV):"
"$bin/flextrack-dump" nodes --count 5
echo "demo: service statistics, one line per node:"
"$bin/flextrack-dump" stats --count 1
echo "demo: running for ${seconds} s; try: $bin/flextrack-dump nodes --format json | head"
wait "${pids[0]}"
