#!/usr/bin/env bash
# Runs every test: Rust (all crates, then godeform-core with no default features and the
# docs without warnings, then the crates as `cargo package` makes them for crates.io:
# godeform-core built from its package, the others packaged) and Python (the bindings
# and torch ops against scipy, POT, libigl and finite differences; the model against
# PyTorch; the trainer). Run scripts/setup.sh first. `--quick`: the quick tier below.
set -euo pipefail
cd "$(dirname "$0")/.."
venv="${GODEFORM_VENV:-$HOME/.cache/godeform/venv}"

# The quick tier for working (CI runs everything below): every Rust test but the
# fuzzer's short runs, and the Python tests but the slowest two (the network on
# lavapipe's wgpu, DDP on two processes); no feature-less build, docs or packaging.
if [ "${1:-}" = "--quick" ]; then
  cargo test --workspace --locked --exclude godeform-fuzz
  "$venv/bin/python" -m pytest tests/python -q -m "not slow"
  exit
fi

cargo test --workspace --locked
cargo test --locked -p godeform-core --no-default-features --lib
RUSTDOCFLAGS="-D warnings" cargo doc --locked --no-deps -p godeform-core -q
cargo package --locked -q --allow-dirty -p godeform-core
# The packaged crate carries its licences (symlinks to the workspace's, packaged as files).
# (The listing is read whole by grep: `grep -q` would stop early and fail tar under pipefail.)
packaged="$(tar -tzf target/package/godeform-core-*.crate)"
for licence in LICENSE-MIT LICENSE-APACHE; do
  grep -x "godeform-core-[^/]*/$licence" <<<"$packaged" >/dev/null ||
    { echo "the packaged godeform-core lacks $licence" >&2; exit 1; }
done
cargo package --locked -q --allow-dirty --no-verify -p godeform-core -p godeform-gpu -p godeform-model -p godeform-cli
"$venv/bin/python" -m pytest tests/python -q
