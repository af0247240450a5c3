#!/bin/bash
# The calibration measurements of docs/evaluation.md ("Calibration"): the state and blind control rows of
# `stp bc` per task, then the gate (`stp calibrate`). Records land in docs/calibration/; work files in
# runs/calibration/. State and blind need no frames of the rollouts (none are rendered) and read no demo
# frames, so the demos are rendered at 16 px (`--set image_size=16`): what the controls see is the same.
# Usage: docs/calibration/run.sh [experts] [dmcontrol] [dmcontrol-mlp] [dmcontrol-scripted] [dmcontrol-image] [metaworld]
#        [metaworld-image] [kitchen]   (each part resumes where it stopped; DMC_TASKS, DMC_SCRIPTED_TASKS, MW_TASKS and
# KITCHEN_TASKS choose the tasks of the dmcontrol, dmcontrol-scripted, metaworld and kitchen parts)
set -euo pipefail
cd "$(dirname "$0")/../.."
export PYTHONPATH=$PWD MUJOCO_GL=egl PYOPENGL_PLATFORM=egl HF_HUB_OFFLINE=1 OMP_NUM_THREADS=1
PY=${PY:-.venv/bin/python}
STP="nice -n 10 $PY -m stp.cli"
RUNS=runs/calibration
# The distilled experts: 24 planner-driven episodes, 3 DAgger rounds of 8, labels = mean of 2 planners, 250 steps.
STP_DISTILL="nice -n 10 $PY -m eval.experts.distill --horizon 250 --first-episodes 24 --rounds 3 --episodes 8 --label-seeds 2 --eval-episodes 8"
DOCS=docs/calibration
mkdir -p $RUNS $DOCS

bc_controls() {  # label suite task demos "overrides..."
  # one run folder per task (RUNS/bc/LABEL/TASK/ROW), so that two run.sh processes can take a label's tasks at once;
  # the record is every task's results so far
  local label=$1 suite=$2 task=$3 demos=$4; shift 4
  for row in state blind; do
    $STP bc --encoder $row --suite $suite --task $task --demos $demos --out $RUNS/bc/$label/$task/$row \
      --workers 1 --no-progress "$@"
    cat $RUNS/bc/$label/*/$row/results.jsonl > $DOCS/bc_${label}_${row}.jsonl.tmp
    mv $DOCS/bc_${label}_${row}.jsonl.tmp $DOCS/bc_${label}_${row}.jsonl
  done
}

scripted_sets() {  # task: the scripted expert's 250-step return (measured once) and the protocol settings using it -> sets
  local json=$DOCS/experts_dmcontrol_scripted_$1.json
  [ -f $json ] || $STP experts --suite dmcontrol --task $1 --episodes 8 --base-seed 300000 --profile gpu horizon=250 \
    expert=scripted --json $json
  local ret=$($PY -c "import json; print(json.load(open('$json'))[0]['return_mean'])")
  sets=(--set horizon=250 --set score=expert --set "expert_returns.$1=$ret" --set demo_min_fraction=0.7
        --set demo_expert=scripted)
}

image_rows() {  # label suite control_steps task...: state, blind, random init and the positive control on 112 px demos
  # (RUNS/demos/LABEL, recorded by the caller) of the tasks, with the protocol settings in `sets`; the positive control
  # (configs/pretrain/cpu_state) trains on those demos (demo seeds, never an evaluation seed); a report beside them
  local label=$1 suite=$2 steps=$3; shift 3
  local tasks=("$@") sources=() task row name
  for task in "${tasks[@]}"; do sources+=("{kind: lerobot, path: $RUNS/demos/$label/$task}"); done
  local state_dim=$($PY -c "import json; print(json.load(open('$RUNS/demos/$label/${tasks[0]}/meta/info.json'))['features']['observation.environment_state']['shape'][0])")
  # another step count than 400 (configs/pretrain/cpu_state's) is another row (state-supervised-STEPS) beside the same rows
  local suffix=; [ $steps = 400 ] || suffix=_$steps
  local control=$RUNS/pretrain/state_$suite$suffix supervised=state-supervised${suffix/_/-}
  local resume=(); [ -d $control/checkpoints ] && resume=(--resume)
  $STP pretrain --config pretrain/cpu_state --out $control "${resume[@]}" --no-progress data.num_workers=1 max_steps=$steps \
    model.kwargs.state_dim=$state_dim "data.sources=[$(IFS=,; echo "${sources[*]}")]"
  for task in "${tasks[@]}"; do
    for row in state:state blind:blind random-init:random:vit_tiny_patch16:112 $supervised:$control; do
      name=${row%%:*}
      $STP bc --encoder ${row#*:} --name $name --suite $suite --task $task --demos $RUNS/demos/$label \
        --out $RUNS/bc/$label/$name --workers 1 --no-progress "${sets[@]}" --set num_demos=25 --set episodes=10 \
        --set bc_eval_every=100
    done
  done
  for name in state blind random-init $supervised; do
    cp $RUNS/bc/$label/$name/results.jsonl $DOCS/bc_${label}_$name.jsonl
  done
  $PY -m stp.cli report $DOCS/bc_${label}_*.jsonl --baseline random-init --out $DOCS/report_$label > $DOCS/report_$label.log 2>&1
}

parts=("$@")
[ ${#parts[@]} -gt 0 ] || parts=(dmcontrol metaworld kitchen)
for part in "${parts[@]}"; do
case $part in
dmcontrol)
  # 250-step episodes; the planner expert's return over them on 8 seeds of its own; demos kept at >= 90% of it.
  for task in ${DMC_TASKS:-reacher-hard walker-walk}; do
    json=$DOCS/experts_dmcontrol_$task.json
    [ -f $json ] || $STP experts --suite dmcontrol --task $task --episodes 8 --base-seed 300000 horizon=250 --json $json
    ret=$($PY -c "import json; print(json.load(open('$json'))[0]['return_mean'])")
    sets=(--set horizon=250 --set score=expert --set "expert_returns.$task=$ret" --set demo_min_fraction=0.9
          --set demo_expert=planner)
    $STP demos --suite dmcontrol --task $task --root $RUNS/demos/dmcontrol --episodes 30 --image-size 16 \
      --horizon 250 "${sets[@]}"
    bc_controls dmcontrol dmcontrol $task $RUNS/demos/dmcontrol "${sets[@]}" --set image_size=16 --set num_demos=25 --seed 100 --seed 200 --seed 300 \
      --set episodes=10 --set bc_eval_every=100
  done ;;
experts)
  # The planner experts' 250-step returns of configs/suites/dmcontrol/cpu.yaml (expert_returns), seeds 300000+.
  for task in finger-spin cheetah-run walker-stand walker-walk; do
    json=$DOCS/experts_dmcontrol_$task.json
    [ -f $json ] || $STP experts --suite dmcontrol --task $task --episodes 4 --base-seed 300000 horizon=250 --json $json
  done ;;
dmcontrol-mlp)
  # The same with the distilled deterministic expert (eval/experts/distill.py; its return on its 8 evaluation seeds).
  for task in reacher-hard; do
    [ -f eval/suites/experts/distilled/$task/mlp.safetensors ] || $STP_DISTILL --task $task
    ret=$($PY -c "import json; print(json.load(open('eval/suites/experts/distilled/$task/summary.json'))['mlp_return'])")
    sets=(--set horizon=250 --set score=expert --set "expert_returns.$task=$ret" --set demo_min_fraction=0.9
          --set demo_expert=mlp)
    $STP demos --suite dmcontrol --task $task --root $RUNS/demos/dmcontrol-mlp --episodes 30 --image-size 16 \
      --horizon 250 "${sets[@]}"
    bc_controls dmcontrol-mlp dmcontrol $task $RUNS/demos/dmcontrol-mlp "${sets[@]}" --set image_size=16 \
      --set num_demos=25 --seed 100 --seed 200 --seed 300 --set episodes=10 --set bc_eval_every=100
  done ;;
dmcontrol-scripted)
  # The scripted experts (eval/suites/experts/dmcontrol_scripted.py): their return over 250 steps on seeds 300000+;
  # demos kept at >= 70% of it (their return depends on the start's distance to the target: 90% would keep only
  # the near starts; a failed episode scores far below 70%). DMC_DEMOS=100: 100 demos (label dmcontrol-scripted-100).
  n=${DMC_DEMOS:-25}; label=dmcontrol-scripted; [ $n = 25 ] || label=dmcontrol-scripted-$n
  for task in ${DMC_SCRIPTED_TASKS:-reacher-easy reacher-hard point_mass-easy cartpole-balance_sparse}; do
    scripted_sets $task
    $STP demos --suite dmcontrol --task $task --root $RUNS/demos/$label --episodes $((n + 5)) --image-size 16 \
      --horizon 250 "${sets[@]}"
    bc_controls $label dmcontrol $task $RUNS/demos/$label "${sets[@]}" --set image_size=16 \
      --set num_demos=$n --seed 100 --seed 200 --seed 300 --set episodes=10 --set bc_eval_every=100
  done ;;
metaworld)
  # MW_DEMOS=50: the same with 50 demos (label metaworld-50), for tasks whose state row is unstable at 25
  n=${MW_DEMOS:-25}; label=metaworld; [ $n = 25 ] || label=metaworld-$n
  for task in ${MW_TASKS:-button-press-topdown hammer assembly bin-picking drawer-open}; do
    $STP demos --suite metaworld --task $task --root $RUNS/demos/$label --episodes $((n + 5)) --image-size 16
    bc_controls $label metaworld $task $RUNS/demos/$label --set image_size=16 --set num_demos=$n --set episodes=10 \
      --set bc_eval_every=100
  done ;;
kitchen)
  # KITCHEN_DEMOS=50: 50 demos (label kitchen-50); KITCHEN_NOISE=0.1: demos recorded with that action noise (the
  # expert corrects it, so the demos show recoveries; label kitchen-50-noise); KITCHEN_EPOCHS: BC epochs (default the
  # paper's 480; e.g. 240 at 100 demos: the gradient steps of 480 epochs at 50); KITCHEN_EPISODES: episodes per seed;
  # KITCHEN_DART=true: the demos' labels are the expert's actions before the noise (noise_free_labels, DART; label
  # suffix -dart); KITCHEN_LABEL: the label instead
  n=${KITCHEN_DEMOS:-25}; label=kitchen; [ $n = 25 ] || label=kitchen-$n
  noise=${KITCHEN_NOISE:-0}; [ $noise = 0 ] || label=$label-noise
  epochs=${KITCHEN_EPOCHS:-480}; [ $epochs = 480 ] || label=$label-e$epochs
  dart=${KITCHEN_DART:-false}; [ $dart = false ] || label=$label-dart  # KITCHEN_DART=true: noise-free labels (DART)
  label=${KITCHEN_LABEL:-$label}  # e.g. kitchen-sites-50-noise: the 92-D state (with the end effector and handle sites)
  episodes=${KITCHEN_EPISODES:-10}  # per seed; state and blind render nothing, so 20 (a narrower interval) is cheap
  for task in ${KITCHEN_TASKS:-slide-cabinet microwave}; do
    $STP demos --suite kitchen --task $task --root $RUNS/demos/$label --episodes $((n + 5)) --image-size 16 \
      action_noise=$noise noise_free_labels=$dart
    bc_controls $label kitchen $task $RUNS/demos/$label --set image_size=16 --set num_demos=$n --set episodes=$episodes \
      --set bc_epochs=$epochs --set bc_eval_every=$epochs --set bc_batch_size=32
  done ;;
metaworld-image)
  # The image rows beside the controls on 112 px demos (the CPU profile's pixels) of MW_IMAGE_TASKS, all paired on
  # the same demos, episode seeds and protocol; CONTROL_STEPS (default 400): the positive control's steps, e.g.
  # CONTROL_STEPS=1200 for docs/evaluation.md's longer run
  tasks=(${MW_IMAGE_TASKS:-button-press-topdown assembly})
  for task in "${tasks[@]}"; do
    $STP demos --suite metaworld --task $task --root $RUNS/demos/metaworld-112 --episodes 30
  done
  sets=(); image_rows metaworld-112 metaworld ${CONTROL_STEPS:-400} "${tasks[@]}" ;;
dmcontrol-image)
  # The same on DMControl (DMC_IMAGE_TASK, one task: the positive control regresses one state layout), scripted demos
  task=${DMC_IMAGE_TASK:-point_mass-easy}
  scripted_sets $task
  $STP demos --suite dmcontrol --task $task --root $RUNS/demos/dmcontrol-112 --episodes 30 --horizon 250 "${sets[@]}"
  sets+=(--seed 100 --seed 200 --seed 300); image_rows dmcontrol-112 dmcontrol ${CONTROL_STEPS:-400} $task ;;
esac
done
$PY -m stp.cli calibrate $DOCS/bc_*.jsonl --out $DOCS/gate.md --json $DOCS/gate.json
[ -z "${NO_PROBE:-}" ] || exit 0   # NO_PROBE=1: the control rows and the gate only
# The proxies on the same demos (16 px frames: the image rows see little; a random-init ViT-tiny at 32 px).
probe() {  # suite task "overrides..."
  local suite=$1 task=$2; shift 2
  [ -f $DOCS/probe_${suite}_$task.json ] || nice -n 10 $PY -m stp.cli probe --encoder state --encoder blind \
    --encoder random:vit_tiny_patch16:32 --demos $RUNS/demos/$suite --suite $suite --task $task \
    --set image_size=16 --set encoder_image_size=32 "$@" --json $DOCS/probe_${suite}_$task.json > $DOCS/probe_${suite}_$task.md
}
probe dmcontrol reacher-hard --set horizon=250
probe metaworld button-press-topdown
probe kitchen light-switch
# The proxies of the image rows on the 112 px demos (after the metaworld-image part): the same encoders as its BC rows.
if [ -d $RUNS/pretrain/state_metaworld/checkpoints ] && [ ! -f $DOCS/probe_metaworld-112.json ]; then
  nice -n 10 $PY -m stp.cli probe --encoder state --encoder blind --encoder random:vit_tiny_patch16:112 \
    --encoder $RUNS/pretrain/state_metaworld --name state --name blind --name random-init --name state-supervised \
    --demos $RUNS/demos/metaworld-112 --suite metaworld --task button-press-topdown --task assembly \
    --json $DOCS/probe_metaworld-112.json > $DOCS/probe_metaworld-112.md
fi
