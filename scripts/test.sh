#!/usr/bin/env bash
# Runs every test: Rust (all crates, then godeform-core with no default features and the
# docs without warnings) and Python (the bindings and torch ops against scipy, POT,
# libigl and finite differences). Run scripts/setup.sh first.
set -euo pipefail
cd "$(dirname "$0")/.."
venv="${GODEFORM_VENV:-$HOME/.cache/godeform/venv}"

cargo test --workspace --locked
cargo test --locked -p godeform-core --no-default-features --lib
RUSTDOCFLAGS="-D warnings" cargo doc --locked --no-deps -p godeform-core -q
"$venv/bin/python" -m pytest tests/python -q
