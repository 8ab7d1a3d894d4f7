#!/usr/bin/env bash
# Sets up everything godeform needs on a fresh machine, and is quick when it already is:
# Mesa's software Vulkan driver (Debian packages), the Rust toolchain check, the Python virtual environment (reused when present, at
# $GODEFORM_VENV, default ~/.cache/godeform/venv), its packages, the release build of
# the `godeform` binary, and the Python extension built into the environment.
set -euo pipefail
cd "$(dirname "$0")/.."

venv="${GODEFORM_VENV:-$HOME/.cache/godeform/venv}"

# Mesa's software Vulkan (lavapipe) gives wgpu an adapter on machines without a GPU, so
# the WGSL kernels run in the tests; headless Chromium opens the HTML report in the tests;
# Open3D (a viewer-compatibility test) needs libusb.
missing=()
for pkg in mesa-vulkan-drivers libvulkan1 chromium-headless-shell libusb-1.0-0; do
  dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
done
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup: installing ${missing[*]}"
    apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${missing[@]}" >/dev/null
  else
    echo "setup: ${missing[*]} not installed (needs root: apt-get install ${missing[*]}); without Vulkan the GPU tests are skipped, without Chromium or libusb the report and viewer tests fail" >&2
  fi
fi

if ! command -v cargo >/dev/null; then
  echo "setup: cargo is not installed; install Rust (https://rustup.rs) first" >&2
  exit 2
fi

if [ ! -x "$venv/bin/python" ]; then
  echo "setup: creating the Python environment at $venv"
  mkdir -p "$(dirname "$venv")"
  python3 -m venv "$venv"
fi
if ! "$venv/bin/python" -m pip install -q --disable-pip-version-check -r requirements-dev.txt; then
  echo "setup: installing Python packages into $venv failed" >&2
  exit 2
fi

# The salient-object network that finds masks in photos (4.6 MB; --large-mask adds the
# full one, 176 MB).
if [ "${1:-}" = --large-mask ]; then
  bash scripts/fetch_salient.sh --large
else
  bash scripts/fetch_salient.sh
fi

echo "setup: building the godeform binary (release)"
cargo build --release --locked -p godeform-cli

echo "setup: building the Python extension into $venv"
(cd crates/godeform-py && VIRTUAL_ENV="$venv" PATH="$venv/bin:$PATH" maturin develop --release --locked -q)
echo "setup: done (Python: $venv/bin/python)"
