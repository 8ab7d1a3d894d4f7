#!/usr/bin/env bash
# Fills assets/ with the embedded default model and its examples:
#   assets/make_model.sh MODEL_DIR TRAIN_DATA TEST_DATA
# MODEL_DIR: a trainer export (model.safetensors + model.json); TRAIN_DATA: the dataset it
# was trained on (templates are taken from it, 3 per category); TEST_DATA: a held-out
# dataset of another seed (one test target per category becomes an example image, with
# its camera and ground-truth points).
set -euo pipefail
model=$1 train=$2 test=$3
here=$(cd "$(dirname "$0")" && pwd)
rm -rf "$here/model" "$here/templates" "$here/examples"
mkdir -p "$here/model" "$here/templates" "$here/examples"
cp "$model/model.safetensors" "$model/model.json" "$here/model/"
chmod 644 "$here/model/"*
python3 - "$train" "$test" "$here" <<'PY'
import json, shutil, sys
from pathlib import Path
train, test, here = (Path(p) for p in sys.argv[1:])
def shapes(root, role):
    out = {}
    for s in json.loads((root / "manifest.json").read_text())["shapes"]:
        if s["role"] == role:
            out.setdefault(s["category"], []).append(root / "shapes" / s["category"] / s["id"])
    return out
for category, folders in shapes(train, "template").items():
    for f in folders[:3]:
        dst = here / "templates" / category / f.name
        dst.mkdir(parents=True)
        for name in ("mesh.ply", "points.ply", "face_parts.npy", "parts.json"):
            shutil.copy(f / name, dst / name)
for category, folders in shapes(test, "test").items():
    f = folders[0]
    dst = here / "examples" / category
    dst.mkdir(parents=True)
    shutil.copy(f / "views/00/rgb.png", dst / "rgb.png")
    shutil.copy(f / "views/00/camera.json", dst / "camera.json")
    shutil.copy(f / "points.ply", dst / "points.ply")
    (dst / "source.txt").write_text(f"{f.name} of the test set (seed {json.loads((test / 'manifest.json').read_text())['config']['seed']})\n")
PY
du -sh "$here/model" "$here/templates" "$here/examples"
