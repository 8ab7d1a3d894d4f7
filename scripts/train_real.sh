#!/usr/bin/env bash
# Fine-tunes the embedded network on procedural plus real meshes (docs/TRAINING.md, "Real
# meshes"), every input rebuilt from committed scripts:
#
#   scripts/train_real.sh WORK [STEPS]
#
# Environment: RUN (the run's name, default real-ft), PROCEDURAL_SHAPES (procedural
# shapes per category, default 120: with the real corpus, a quarter of the training
# samples are real), LR (peak learning rate, default 2e-4), REAL (0: train on the
# procedural set alone, no corpus), PART_LABELS (1: train the template's part-label input,
# docs/MODEL.md step 7b, with PART_DROPOUT, default 0.3, of the templates unlabelled, and
# the embedding's own peak learning rate PART_LR, default 3e-3), SETS (more trainer
# settings, space-separated FIELD=VALUE, e.g. SETS="loss.flow_matching=20").
#
# WORK/corpus        the real-mesh corpus (scripts/real_corpus.sh; kept when there)
# WORK/procedural-N  procedural shapes as the embedded model's data, N per category
# WORK/mixed-N       both as one `<category>/<id>/model.ply` folder (symlinks) and its
#                    splits.json: procedural roles as generated, real ones by source family
#                    (real meshes of categories too thin to train on are test targets)
# WORK/train-mixed-N its dataset (`dataset import --splits`)
# WORK/runs/RUN      the run: log, curves, checkpoints, model.safetensors
#
# Rerunning the script resumes: the corpus, the data and the dataset are kept when
# complete, and the run continues from its checkpoint.
set -euo pipefail
cd "$(dirname "$0")/.."
work="${1:?usage: scripts/train_real.sh WORK [STEPS]}"
steps="${2:-1500}"
run_name="${RUN:-real-ft}"
shapes="${PROCEDURAL_SHAPES:-120}"
lr="${LR:-2e-4}"
real="${REAL:-1}"
part_labels=()
sets=()
for item in ${SETS:-}; do sets+=(--set "$item"); done
[ "${PART_LABELS:-0}" = 1 ] && part_labels=(--set part_labels=true --set part_dropout="${PART_DROPOUT:-0.3}" --set part_lr="${PART_LR:-3e-3}")
venv="${GODEFORM_VENV:-$HOME/.cache/godeform/venv}"
bin=target/release/godeform
settings=(--resolution 128 --views 8 --points 1024 --seed 1)
mkdir -p "$work/runs"

[ "$real" = 0 ] || [ -e "$work/corpus/splits.json" ] || bash scripts/real_corpus.sh "$work/corpus"
# Resumes when interrupted, and is quick when complete.
"$bin" dataset generate "$work/procedural-$shapes" --shapes-per-category "$shapes" --templates 10 \
  --aspect-jitter 0.25 --extra-categories lamp,display,loudspeaker,watercraft \
  --appearance random "${settings[@]}"

data="$work/procedural-$shapes"
if [ "$real" != 0 ]; then
"$venv/bin/python" - "$work" "$shapes" <<'PY'
import json, os, sys
from pathlib import Path
work, shapes = Path(sys.argv[1]), sys.argv[2]
# Real categories with a procedural family but too few meshes to train on: test only.
REAL_TEST_ONLY = {"chair", "table", "cabinet", "bottle", "lamp", "bench"}
mixed_root = work / f"mixed-{shapes}"
mixed = mixed_root / "meshes"
roles, unseen = {}, set()
procedural = json.loads((work / f"procedural-{shapes}" / "manifest.json").read_text())
links = []
for e in procedural["shapes"]:
    src = work / f"procedural-{shapes}" / "shapes" / e["category"] / e["id"]
    links.append((src, e["category"], e["id"], "mesh.ply"))
    roles[f"{e['category']}/{e['id']}"] = e["role"]
    if not e["seen"]:
        unseen.add(e["category"])
trained = {e["category"] for e in procedural["shapes"] if e["seen"]}
for key, role in json.loads((work / "corpus" / "splits.json").read_text()).items():
    category, shape_id = key.split("/")
    links.append((work / "corpus" / "meshes" / category / shape_id, category, shape_id, "model.ply"))
    if category in REAL_TEST_ONLY and role == "train":
        role = "test"
    roles[key] = role
    if category not in trained:
        unseen.add(category)
for src, category, shape_id, mesh in links:
    dst = mixed / category / shape_id
    dst.mkdir(parents=True, exist_ok=True)
    for name, target in (("model.ply", mesh), ("face_parts.npy", "face_parts.npy"), ("parts.json", "parts.json")):
        link = dst / name
        if not link.is_symlink():
            os.symlink((src / target).resolve(), link)
(mixed_root / "splits.json").write_text(json.dumps(roles, indent=1, sort_keys=True))
(mixed_root / "unseen.txt").write_text(",".join(sorted(unseen)))
counts = {r: sum(1 for v in roles.values() if v == r) for r in ("template", "train", "test")}
print(f"mixed: {len(roles)} shapes {counts}, unseen {sorted(unseen)}", file=sys.stderr)
PY

mixed="$work/mixed-$shapes"
data="$work/train-mixed-$shapes"
"$bin" dataset import "$mixed/meshes" "$data" --splits "$mixed/splits.json" \
  --unseen "$(cat "$mixed/unseen.txt")" "${settings[@]}"
fi

run="$work/runs/$run_name"
if [ -e "$run/checkpoint.pt" ]; then
  exec "$venv/bin/python" -m godeform.train run "$data" "$run" --resume --threads 1
fi
exec "$venv/bin/python" -m godeform.train run "$data" "$run" --threads 1 \
  --set seed=8 --set model='"assets/model/model.json"' \
  --set init_weights='"assets/model/model.safetensors"' --set nearest_pairs=0.5 \
  --set optim.steps="$steps" --set optim.lr="$lr" --set optim.grad_clip=1.0 --set log_every=10 \
  --set part_mismatch=0.3 "${part_labels[@]}" "${sets[@]}"
