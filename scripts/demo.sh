#!/usr/bin/env bash
# The README's first command: build oislam and run the main job on the built-in default
# (the simulated harbour mission). Extra arguments go to `oislam demo`.
set -euo pipefail
cd "$(dirname "$0")/.."
command -v cargo >/dev/null || { echo "cargo not found: install Rust (rustup) first" >&2; exit 1; }
cargo build --release --locked --bin oislam
exec ./target/release/oislam demo "$@"
