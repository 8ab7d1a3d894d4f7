#!/usr/bin/env bash
# Every output a user sees, written by two godeform binaries, compared byte for byte:
# datasets in the three appearances, deform (PLY, panel, turntable, pose JSON and camera
# PLY, with mask and depth), fit, template prepare, eval rows (timings dropped) and
# metrics. For a refactor that must change nothing (issue 20):
#
#   git worktree add /tmp/old <commit> && (cd /tmp/old && cargo build --release -p godeform-cli)
#   scripts/same_outputs.sh /tmp/old/target/release/godeform target/release/godeform /tmp/same
#
# Exit 0 when every file is the same, 1 (with the diff) when one differs.
set -euo pipefail
old=$(realpath "$1"); new=$(realpath "$2"); out=$3
cd "$(dirname "$0")/.."
export RAYON_NUM_THREADS=1

outputs() {  # BINARY FOLDER
  local g=$1 o=$2
  rm -rf "$o"; mkdir -p "$o"
  for a in parts plain random; do
    "$g" dataset generate "$o/data-$a" --seed 5 --shapes-per-category 2 --templates 1 \
        --resolution 64 --views 2 --points 1024 --appearance $a -q > /dev/null
  done
  "$g" deform --template assets/templates/chair/chair_0000 --image assets/examples/chair/rgb.png \
      --out "$o/d.ply" --render "$o/d.png" --pose-out "$o/pose.json" --turntable "$o/turn.png" \
      --device cpu -q --format json > "$o/deform.json"
  local data=$o/data-random
  local view; view=$(ls -d "$data"/shapes/chair/*/views/00 | tail -1)
  local template; template=$(ls -d "$data"/shapes/chair/* | head -1)
  "$g" deform --template "$template" --image "$view/rgb.png" --mask "$view/mask.png" \
      --depth "$view/depth.png" --camera "$view/camera.json" --out "$o/dm.ply" --render "$o/dm.png" \
      --device cpu -q > /dev/null
  "$g" fit --template "$template" --depth "$view/depth.png" --camera "$view/camera.json" \
      --out "$o/fit.ply" --render "$o/fit.png" -q > /dev/null
  "$g" template prepare assets/templates/table/table_0000 --out "$o/table.prepared" -q > /dev/null
  "$g" eval "$data" --method identity --method fit --method model --selection random,oracle \
      --results "$o/eval.jsonl" --format json -q > "$o/eval-table.json"
  "$g" metrics "$o/d.ply" assets/examples/chair/points.ply --format json > "$o/metrics.json"
  # Timings differ from run to run; the lock names the process.
  python3 - "$o" <<'PY'
import json, sys
from pathlib import Path
o = Path(sys.argv[1])
d = json.loads((o / "deform.json").read_text())
for k in ("seconds_per_image", "template_seconds", "profile"):
    d.pop(k, None)
(o / "deform.json").write_text(json.dumps(d, sort_keys=True))
rows = [json.loads(line) for line in (o / "eval.jsonl").read_text().splitlines() if line]
for r in rows:
    for k in [k for k in r if "second" in k]:
        r.pop(k)
(o / "eval.jsonl").write_text("\n".join(json.dumps(r, sort_keys=True) for r in rows))
(o / "eval.jsonl.lock").unlink(missing_ok=True)
PY
}

# Both write into the same folder name, so the paths inside the outputs are the same.
mkdir -p "$out"
outputs "$old" "$out/run" && rm -rf "$out/old" && mv "$out/run" "$out/old"
outputs "$new" "$out/run" && rm -rf "$out/new" && mv "$out/run" "$out/new"
if diff -r "$out/old" "$out/new"; then
  echo "same: $(find "$out/old" -type f | wc -l) files"
else
  exit 1
fi
