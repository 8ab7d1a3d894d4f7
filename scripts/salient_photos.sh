#!/usr/bin/env bash
# The photos of the salient network's fine-tune term that keeps it close to the original
# (scripts/salient_finetune.py --keep; docs/MODEL.md "Automatic masks"): OpenCV's sample
# images from the Debian package opencv-doc (Apache-2.0 and BSD-3-Clause, its copyright
# file), fetched with `apt-get download` (never installed) and unpacked with dpkg-deb;
# the stereo-calibration chessboards (left*, right* with a number) and the digits sheet
# are left out.
#
#   bash scripts/salient_photos.sh OUT_DIR
set -euo pipefail
out="${1:?usage: scripts/salient_photos.sh OUT_DIR}"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
(cd "$tmp" && apt-get download opencv-doc >/dev/null 2>&1) || {
  echo "salient_photos: apt-get download opencv-doc failed (run apt-get update first?)" >&2
  exit 2
}
dpkg-deb -x "$tmp"/opencv-doc_*.deb "$tmp/x"
data="$tmp/x/usr/share/doc/opencv-doc/examples/data"
mkdir -p "$out"
for f in "$data"/*.jpg "$data"/*.png; do
  case "$(basename "$f")" in
    left[0-9]* | right[0-9]* | digits.png) continue ;;
  esac
  cp "$f" "$out/"
done
cp "$tmp/x/usr/share/doc/opencv-doc/copyright" "$out/COPYRIGHT-opencv-doc"
echo "salient_photos: $(ls "$out" | grep -c -E '\.(jpg|png)$') photos in $out" >&2
