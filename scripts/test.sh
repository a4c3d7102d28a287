#!/usr/bin/env bash
# Installs what the tests need and runs every test of the workspace (the README's second command;
# CI runs it through .ci/run). Release profile: the renderer and the simulated harvests in the tests are
# too slow unoptimised, and the release build is shared with `harvester sim`.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! command -v cargo >/dev/null 2>&1; then
    echo "cargo not found: install the Rust toolchain (rustup) first" >&2
    exit 1
fi
rustup component add rustfmt clippy >/dev/null 2>&1 || true

for deps in scripts/deps.d/*.sh; do
    [ -e "$deps" ] || continue
    # shellcheck source=/dev/null
    . "$deps"
done

cargo fmt --all -- --check
cargo clippy --workspace --all-targets --release -- -D warnings
# The hardware-in-the-loop tests start the emulated controller, the emulated cell and `harvester run`
# as processes: build both binaries first.
cargo build --release -p firmware_stub --bin firmware_stub -p control --bin harvester
cargo test --workspace --release
