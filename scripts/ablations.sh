#!/usr/bin/env bash
# Trains the ablations of the paper's Table 2 one after another with the same budget:
#   scripts/ablations.sh DATA RUNS STEPS ENCODER [--set FIELD=VALUE ...]
# Each variant goes to RUNS/<name>; a finished one (model.safetensors) is skipped, an
# interrupted one resumed (with its stored config), so rerunning the script after a stop
# continues the work. The extra --set options apply to every variant's fresh start;
# THREADS (default 1) sets torch's threads, PYTHON the interpreter, VARIANTS (default
# all, in the order below) which variants this process trains: two processes with
# disjoint VARIANTS share the work.
set -euo pipefail
data=$1 runs=$2 steps=$3 encoder=$4
shift 4
python=${PYTHON:-python}
threads=${THREADS:-1}
declare -A variants=(
  [full]=""
  [single_view]="--set ablation.view_aggregation=false"
  [no_primary_view]="--set ablation.primary_view_selection=false"
  [no_pose_embedding]="--set ablation.pose_embedding=false"
  [no_propagation]="--set ablation.propagation=false"
  [no_alignment]="--set ablation.relational_alignment=false"
  [no_flow_matching]="--set flow_matching=false"
  # The paper's own definitions of three rows (docs/TRAINING.md, "Ablation switches").
  [paper_single_view]="--set ablation.multi_view_template=false"
  [paper_no_primary_view]="--set ablation.primary_view_query=false"
  [paper_no_pose_aware]="--set ablation.pose_aware_fusion=false"
  # The silhouette term's forms (issue 25): the paper's squared difference over the K
  # template views, soft IoU in those views, and no silhouette term at all.
  [sil_paper]="--set silhouette.views=\"template\" --set silhouette.compare=\"l2\""
  [sil_template_iou]="--set silhouette.views=\"template\""
  [no_silhouette]="--set loss.silhouette=0"
)
for name in ${VARIANTS:-full single_view no_primary_view no_pose_embedding no_propagation no_alignment no_flow_matching paper_single_view paper_no_primary_view paper_no_pose_aware sil_paper sil_template_iou no_silhouette}; do
  if [[ -z "${variants[$name]+set}" ]]; then
    echo "unknown variant $name" >&2
    exit 2
  fi
  run="$runs/$name"
  if [[ -f "$run/model.safetensors" ]]; then
    echo "$name: done"
    continue
  fi
  if [[ -f "$run/checkpoint.pt" ]]; then
    echo "$name: resuming"
    "$python" -m godeform.train run "$data" "$run" --resume --threads "$threads"
  else
    echo "$name: training"
    # shellcheck disable=SC2086
    "$python" -m godeform.train run "$data" "$run" ${variants[$name]} \
      --set encoder_weights="\"$encoder\"" --set optim.steps="$steps" --threads "$threads" "$@"
  fi
done
