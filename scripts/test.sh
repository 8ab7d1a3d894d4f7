#!/usr/bin/env bash
# Runs every test: Rust (all crates, then godeform-core with no default features and the
# docs without warnings, then the crates as `cargo package` makes them for crates.io:
# godeform-core built from its package, the others packaged) and Python (the bindings and torch ops against scipy, POT,
# libigl and finite differences). Run scripts/setup.sh first.
set -euo pipefail
cd "$(dirname "$0")/.."
venv="${GODEFORM_VENV:-$HOME/.cache/godeform/venv}"

cargo test --workspace --locked
cargo test --locked -p godeform-core --no-default-features --lib
RUSTDOCFLAGS="-D warnings" cargo doc --locked --no-deps -p godeform-core -q
cargo package --locked -q --allow-dirty -p godeform-core
cargo package --locked -q --allow-dirty --no-verify -p godeform-gpu -p godeform-model -p godeform-cli
"$venv/bin/python" -m pytest tests/python -q
