#!/bin/bash
# The supervised positive control trained longer: configs/pretrain/cpu_state for STEPS steps (default 1200) on the
# 112 px demos of run.sh's metaworld-image part (run that first), then frozen BC on the same tasks, seeds and
# episodes as that part's rows, so `stp report docs/calibration/bc_metaworld-112_*.jsonl --baseline random-init`
# pairs it with them. Usage: docs/calibration/positive_control.sh [STEPS]   (resumes where it stopped)
set -euo pipefail
cd "$(dirname "$0")/../.."
export PYTHONPATH=$PWD MUJOCO_GL=egl PYOPENGL_PLATFORM=egl HF_HUB_OFFLINE=1 OMP_NUM_THREADS=1
PY=${PY:-.venv/bin/python}
STP="nice -n 10 $PY -m stp.cli"
RUNS=runs/calibration
DOCS=docs/calibration
steps=${1:-1200}
tasks=(button-press-topdown assembly)
sources=()
for task in "${tasks[@]}"; do sources+=("{kind: lerobot, path: $RUNS/demos/metaworld-112/$task}"); done
control=$RUNS/pretrain/state_metaworld_$steps
resume=(); [ -d $control/checkpoints ] && resume=(--resume)
$STP pretrain --config pretrain/cpu_state --out $control "${resume[@]}" --no-progress data.num_workers=1 max_steps=$steps \
  "data.sources=[$(IFS=,; echo "${sources[*]}")]"
name=state-supervised-$steps
for task in "${tasks[@]}"; do
  $STP bc --encoder $control --name $name --suite metaworld --task $task --demos $RUNS/demos/metaworld-112 \
    --out $RUNS/bc/metaworld-112/$name --workers 1 --no-progress --set num_demos=25 --set episodes=10 --set bc_eval_every=100
done
cp $RUNS/bc/metaworld-112/$name/results.jsonl $DOCS/bc_metaworld-112_$name.jsonl
$PY -m stp.cli report $DOCS/bc_metaworld-112_*.jsonl --baseline random-init --out $DOCS/report_metaworld-112 \
  > $DOCS/report_metaworld-112.log 2>&1
