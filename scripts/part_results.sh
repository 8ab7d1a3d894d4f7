#!/usr/bin/env bash
# The numbers of docs/RESULTS.md "Part labels as an input": Table 1's test set (seed 200,
# random appearance) and its plain twin, identity and each model under retrieved,
# random and oracle templates (CD, EMD, S-IoU, part accuracy beside its ceiling), each
# labelled model also with its templates unlabelled (PyTorch predictions, scored the
# same way), and the contact maps and grasps it carries (scripts/downstream.py).
#
#   scripts/part_results.sh WORK [MODEL_DIR ...]
#
# WORK: where the test sets go (WORK/test-data, WORK/test-plain, generated when missing);
# MODEL_DIR: folders with model.safetensors and model.json (default: the embedded model).
# Results accumulate in WORK/test-*/eval/results.jsonl (a rerun scores only what is
# missing); tables come from `godeform eval` and scripts/paired_differences.py.
set -euo pipefail
cd "$(dirname "$0")/.."
work="${1:?usage: scripts/part_results.sh WORK [MODEL_DIR ...]}"
shift
models=("$@")
[ ${#models[@]} -gt 0 ] || models=(assets/model)
venv="${GODEFORM_VENV:-$HOME/.cache/godeform/venv}"
bin=target/release/godeform
set_args=(--seed 200 --shapes-per-category 220 --templates 10 --resolution 128 --views 8 --points 1024)
[ -e "$work/test-data/manifest.json" ] || "$bin" dataset generate "$work/test-data" "${set_args[@]}"
[ -e "$work/test-plain/manifest.json" ] || "$bin" dataset generate "$work/test-plain" "${set_args[@]}" --appearance plain

for data in "$work/test-data" "$work/test-plain"; do
  results="$data/eval/results.jsonl"
  "$bin" eval "$data" --method identity --selection retrieved,random,oracle --results "$results"
  for m in assets/model "${models[@]}"; do
    "$bin" eval "$data" --method model --weights "$m/model.safetensors" \
      --selection retrieved,random,oracle --results "$results"
    labelled=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1])).get("part_labels") and "labelled" or "")' "$m/model.json")
    if [ -n "$labelled" ]; then
      # The unknown-part path: the same network shown no labels (random templates).
      out="$data/eval/unlabelled/$(sha256sum "$m/model.safetensors" | cut -c1-16)"
      "$venv/bin/python" -m godeform.train predict "$m" "$data" "$out" --unlabelled --threads 1
      "$bin" eval "$data" --method "predictions:$out" --selection random --results "$results"
    fi
  done
  for selection in random retrieved oracle; do
    "$venv/bin/python" scripts/paired_differences.py identity "$results" --selection "$selection"
  done
done

# Contact maps and grasps carried to the target (random templates, Table 1's set).
data="$work/test-data"
methods=()
for dir in "$data"/eval/predictions/model@*/; do
  methods+=(--method "$(basename "$dir")=$dir")
done
"$venv/bin/python" scripts/downstream.py "$data" --pairs "$data/eval/results.jsonl" "${methods[@]}" \
  --out "$data/eval/downstream.jsonl"
