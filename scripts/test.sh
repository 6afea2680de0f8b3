#!/usr/bin/env bash
# The test command (README, .ci/run): installs what the tests need, then runs them all.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! command -v cargo >/dev/null 2>&1; then
    echo "scripts/test.sh: cargo is not installed (https://rustup.rs)" >&2
    exit 1
fi

# The end-to-end tests start the binaries as processes: build them first (cargo test only
# builds the binaries of packages that have integration tests of their own).
cargo build --workspace --bins --locked
cargo test --workspace --locked
