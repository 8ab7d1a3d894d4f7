#!/usr/bin/env bash
# Recomputes every number of docs/RESULTS.md (resumable: finished pairs and predictions
# are kept under TEST/eval/):
#   scripts/results.sh TEST ABLATION_RUNS
# TEST: the held-out dataset (docs/TRAINING.md, "The embedded default model");
# ABLATION_RUNS: the folder scripts/ablations.sh trained into. The model is the
# embedded one (assets/model); PYTHON is the interpreter with godeform installed.
set -euo pipefail
test=$1 runs=$2
python=${PYTHON:-python}
godeform=${GODEFORM:-target/release/godeform}
eval_dir="$test/eval"

echo "== Table 1: identity, fit, the model (multi-view), with all three selections"
"$godeform" eval "$test" --method identity --method fit --method model \
  --selection retrieved,random,oracle --results "$eval_dir/results.jsonl" \
  --grid docs/results/grid.png

echo "== Table 1: the model with the single-view switch at test time (PyTorch)"
# Predictions are kept per weights (the first 16 hex digits of their SHA-256), so that a
# new embedded model never reuses the old one's.
weights=$(sha256sum assets/model/model.safetensors | cut -c1-16)
for selection in random retrieved; do
  pick=random
  [[ $selection == retrieved ]] && pick="$eval_dir/retrieved-canonical.json"
  "$python" -m godeform.train predict assets/model "$test" \
    "$eval_dir/single-view-$weights-$selection" --selection "$pick" --switch view_aggregation=false
  "$godeform" eval "$test" --method "predictions:$eval_dir/single-view-$weights-$selection" \
    --selection "$selection" --results "$eval_dir/single-view.jsonl"
done

echo "== Table 2: the ablations, random templates"
# Kept per ablation set (the name of ABLATION_RUNS), so that two sets never mix.
set_name=$(basename "$runs")
ablations="$eval_dir/ablations/$set_name" ablation_results="$eval_dir/ablations-$set_name.jsonl"
for run in "$runs"/*/; do
  name=$(basename "$run")
  [[ -f "$run/model.safetensors" ]] || { echo "$name: not trained yet, skipped"; continue; }
  "$python" -m godeform.train predict "$run" "$test" "$ablations/$name"
  "$godeform" eval "$test" --method "predictions:$ablations/$name" \
    --selection random --results "$ablation_results"
done
# The budget-matched full network with its aggregation switched off at test time.
"$python" -m godeform.train predict "$runs/full" "$test" \
  "$ablations/full_test_single_view" --switch view_aggregation=false
"$godeform" eval "$test" --method "predictions:$ablations/full_test_single_view" \
  --selection random --results "$ablation_results"

echo "== paired differences"
for selection in random retrieved oracle; do
  "$python" scripts/paired_differences.py identity "$eval_dir/results.jsonl" --selection "$selection"
  "$python" scripts/paired_differences.py fit "$eval_dir/results.jsonl" --selection "$selection"
done
"$python" scripts/paired_differences.py full "$ablation_results"
