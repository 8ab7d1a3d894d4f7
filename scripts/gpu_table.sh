#!/usr/bin/env bash
# Issue 22's GPU table on a machine with a GPU, from a godeform binary built elsewhere:
#   scripts/gpu_table.sh [BINARY] [OUT_DIR]
# (default target/release/godeform and ./gpu-table). Needs a Vulkan loader and the GPU's
# Vulkan driver; with Debian packages of the loader unpacked into ./.gl (libvulkan1 and
# the GL/EGL libraries), they are installed first. Writes the adapter's name, the kernel
# table with and without subgroup kernels, and the network's stage tables for the tiny
# and paper configs, each as text and JSON.
set -euo pipefail
bin=${1:-target/release/godeform}
out=${2:-gpu-table}
mkdir -p "$out"
if compgen -G ".gl/*.deb" > /dev/null; then
  for f in .gl/*.deb; do dpkg -x "$f" /; done
  ldconfig
fi
# The NVIDIA driver's Vulkan and EGL manifests, where the loader does not find them.
for icd in /usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json; do
  [[ -f $icd && -z ${VK_DRIVER_FILES:-} ]] && export VK_DRIVER_FILES=$icd
done
(nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv || true) > "$out/gpu.txt"
"$bin" bench kernels --device gpu --seconds 2 | tee "$out/kernels.md"
GODEFORM_GPU_SUBGROUPS=0 "$bin" bench kernels --device gpu --seconds 2 | tee "$out/kernels-plain.md"
"$bin" bench kernels --device gpu --seconds 2 --format json > "$out/kernels.json"
"$bin" bench model --device gpu --seconds 5 | tee "$out/model.md"
"$bin" bench model --device cpu --config assets/configs/tiny.json --seconds 3 | tee "$out/model-cpu.md"
