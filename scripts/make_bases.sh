#!/usr/bin/env bash
# Regenerate the frozen bases: scripted demonstrations -> pretraining (diffusion, flow) -> 200-episode
# evaluation, for each task given (default: all). Fetch pick-place bases are copied into the
# package (src/pss/assets/bases) as the built-in default.
#
#   scripts/make_bases.sh [TASK ...]   env: EPOCHS_FETCH (3000), EPOCHS_ROBOMIMIC (200), EPOCHS_SQUARE (200),
#                                       EPOCHS_ROBOT (3000: the robot default, flow H = 8),
#                                       EPOCHS_ROBOT_DIFFUSION (1000: the shipped diffusion H = 8 base)
# TASK fetch-pick-place-h8 is the robot runtime's bases: Fetch pick-and-place, chunks of 8, flow (the
# robot default: 0.85 open loop) and diffusion (0.145; 3000 epochs gave 0.295, docs/tasks.md).
# TASK fetch-pick-place-visual is the visual base: 64x64 frames of external_camera_0 and the
# robot's proprioception (docs/visual.md), diffusion; env EPOCHS_VISUAL (150).
#
# The paper trains 3000 epochs; on 2 CPU cores the RoboMimic bases get fewer (documented in the README).
#
# Resumable: each step is skipped when its output exists, and pss demos / pss pretrain resume.
# An evaluation writes eval.json only when it has finished (a cut one is redone, not skipped).
set -euo pipefail
cd "$(dirname "$0")/.."
PSS=${PSS:-.venv/bin/pss}
EPOCHS_FETCH=${EPOCHS_FETCH:-3000}
EPOCHS_ROBOMIMIC=${EPOCHS_ROBOMIMIC:-200}
EPOCHS_SQUARE=${EPOCHS_SQUARE:-200}
EPOCHS_ROBOT=${EPOCHS_ROBOT:-3000}
EPOCHS_ROBOT_DIFFUSION=${EPOCHS_ROBOT_DIFFUSION:-1000}
EPOCHS_VISUAL=${EPOCHS_VISUAL:-150}
EVAL_EPISODES=${EVAL_EPISODES:-200}
TASKS=("$@")
[ ${#TASKS[@]} -eq 0 ] && TASKS=(fetch-pick-place fetch-push robomimic-lift robomimic-can robomimic-square fetch-pick-place-h8 fetch-pick-place-visual)
export OMP_NUM_THREADS=1

robot_base() { # the robot runtime's long-chunk bases (H = 8), shipped beside the others
  local data=data/fetch-pick-place fam out epochs
  [ -f "$data/demos.json" ] || $PSS demos --task fetch-pick-place --out "$data" --episodes 300 --no-progress > /dev/null
  for fam in flow diffusion; do
    out=outputs/bases/fetch-pick-place_${fam}_h8 epochs=$EPOCHS_ROBOT
    [ $fam = diffusion ] && epochs=$EPOCHS_ROBOT_DIFFUSION
    [ -f "$out/summary.json" ] || $PSS pretrain --data "$data" --out "$out" --arch small --family $fam --horizon 8 \
      --epochs "$epochs" --task fetch-pick-place --device cpu --no-progress > "$out.log" 2>&1
    [ -f "$out/eval.json" ] || { $PSS eval --checkpoint "$out/best.pt" --task fetch-pick-place --episodes "$EVAL_EPISODES" \
      --n-envs 2 --no-progress --json > "$out/eval.json.tmp"; mv "$out/eval.json.tmp" "$out/eval.json"; }
    cp "$out/best.pt" "src/pss/assets/bases/fetch-pick-place_${fam}_h8.pt"
    $PSS eval --checkpoint "src/pss/assets/bases/fetch-pick-place_${fam}_h8.pt" --task fetch-pick-place \
      --episodes "$EVAL_EPISODES" --n-envs 2 --no-progress --json > "docs/bases/fetch-pick-place_${fam}_h8.eval.json"
  done
}

visual_base() { # the visual base: it reads a camera frame and the proprioception, not the object
  local data=data/fetch-pick-place-visual out=outputs/bases/fetch-pick-place_diffusion_visual
  [ -f "$data/demos.json" ] || MUJOCO_GL=${MUJOCO_GL:-egl} $PSS demos --task fetch-pick-place --out "$data" \
    --episodes 300 --camera external_camera_0 --image-size 64 --no-progress > /dev/null
  [ -f "$out/summary.json" ] || $PSS pretrain --data "$data" --out "$out" --arch small --family diffusion \
    --horizon 4 --camera external_camera_0 --task fetch-pick-place --batch-size 64 --lr 3e-4 \
    --epochs "$EPOCHS_VISUAL" --val-every 10 --save-every 5 --snapshot-every 50 --warmup-steps 500 \
    --device cpu --no-progress > "$out.log" 2>&1
  [ -f "$out/eval.json" ] || { MUJOCO_GL=${MUJOCO_GL:-egl} $PSS eval --checkpoint "$out/best.pt" \
    --task fetch-pick-place --episodes "$EVAL_EPISODES" --n-envs 2 --no-progress --json > "$out/eval.json.tmp"
    mv "$out/eval.json.tmp" "$out/eval.json"; }
  cp "$out/best.pt" src/pss/assets/bases/fetch-pick-place_diffusion_visual.pt
  cp "$out/eval.json" docs/bases/fetch-pick-place_diffusion_visual.eval.json
}

for task in "${TASKS[@]}"; do
  [ "$task" = fetch-pick-place-h8 ] && { robot_base; continue; }
  [ "$task" = fetch-pick-place-visual ] && { visual_base; continue; }
  case "$task" in
    fetch-*) arch=small; epochs=$EPOCHS_FETCH ;;
    robomimic-lift) arch=lift; epochs=$EPOCHS_ROBOMIMIC ;;
    robomimic-can) arch=can; epochs=$EPOCHS_ROBOMIMIC ;;
    robomimic-square) arch=square; epochs=$EPOCHS_SQUARE ;;
    *) echo "unknown task $task"; exit 2 ;;
  esac
  data=data/$task
  mkdir -p outputs/bases
  [ -f "$data/demos.json" ] || $PSS demos --task "$task" --out "$data" --episodes 300 --no-progress > /dev/null
  # the two families train side by side (one core each)
  for fam in diffusion flow; do
    out=outputs/bases/${task}_$fam
    if [ ! -f "$out/summary.json" ]; then
      $PSS pretrain --data "$data" --out "$out" --arch $arch --family $fam --epochs "$epochs" \
        --task "$task" --device cpu --no-progress > "$out.log" 2>&1 &
    fi
  done
  wait
  for fam in diffusion flow; do
    out=outputs/bases/${task}_$fam
    [ -f "$out/eval.json" ] || { $PSS eval --checkpoint "$out/best.pt" --task "$task" --episodes "$EVAL_EPISODES" \
      --n-envs 2 --no-progress --json > "$out/eval.json.tmp"; mv "$out/eval.json.tmp" "$out/eval.json"; }
    case "$task" in  # the bases that ship inside the package (EMA weights only)
      fetch-pick-place|robomimic-lift|robomimic-can|robomimic-square) cp "$out/best.pt" "src/pss/assets/bases/${task}_$fam.pt" ;;
    esac
  done
done
[ -n "${NO_TABLE:-}" ] || { .venv/bin/python scripts/bases_table.py docs/bases.md; cat docs/bases.md; }
