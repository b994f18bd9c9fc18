#!/usr/bin/env bash
# The test command of the README, and what CI runs: formatting, lints, then every test in
# release (the simulator and the numerics are heavy). Tests that need ../shared/data say
# "SKIPPED" when it is absent and still pass.
set -euo pipefail
cd "$(dirname "$0")/.."
command -v cargo >/dev/null || { echo "cargo not found: install Rust (rustup) first" >&2; exit 1; }
rustup component add rustfmt clippy >/dev/null 2>&1 || true
# Real peers the tests compare against (PyPI). Without them those checks say they were skipped.
if command -v python3 >/dev/null; then
  python3 -c "import gtsam" 2>/dev/null || python3 -m pip install --quiet --disable-pip-version-check gtsam==4.3.0 \
    || echo "gtsam could not be installed: the live GTSAM comparison will be skipped"
  python3 -c "import pymavlink" 2>/dev/null || python3 -m pip install --quiet --disable-pip-version-check pymavlink==2.4.50 \
    || echo "pymavlink could not be installed: the MAVLink peer test will be skipped"
fi
cargo fmt --all --check
cargo clippy --workspace --all-targets --release --locked -- -D warnings
cargo test --workspace --release --locked
