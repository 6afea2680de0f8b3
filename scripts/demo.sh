#!/usr/bin/env bash
# The main job (README): 17 emulated nodes worn by a virtual performer who goes through the
# calibration poses and then walks; a client queries them and prints the decoded frames.
set -euo pipefail
cd "$(dirname "$0")/.."

cargo build --release --locked -p flextrack-sim
sim=target/release/flextrack-sim
seconds=${DEMO_SECONDS:-20}

"$sim" --nodes 17 --motion calibrate --duration "$seconds" &
sim_pid=$!
trap 'kill "$sim_pid" 2>/dev/null || true; wait "$sim_pid" 2>/dev/null || true' EXIT INT TERM
sleep 1
for n in 1 9 17; do
    "$sim" query "127.0.1.$n:9250" --count 2
done
echo "demo: the emulator keeps running for ${seconds} s; query it with any UDP tool, e.g."
echo "      printf '\\x00' | nc -u -w1 127.0.1.1 9250 | xxd"
wait "$sim_pid"
