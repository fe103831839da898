#!/usr/bin/env bash
# CPU-scale study on RoboMimic Can (issue 4, item 9, "if the budget allows"): PSS (k=8) against
# full latent on our Can diffusion base (outputs/bases/robomimic-can_diffusion, from
# scripts/make_bases.sh robomimic-can), presets diffusion-can-{pss,full}-cpu cut to 60k env steps
# (the presets' 150k did not fit this session's CPU time), 100-episode evaluations every 30k.
# Then docs/can_study.md and docs/can_study.png.  Resumable (each run resumes).
#   scripts/can_study.sh [SEEDS...]   (default: 0 1)
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1
SEEDS=("$@"); [ ${#SEEDS[@]} -eq 0 ] && SEEDS=(0 1)
CK=outputs/bases/robomimic-can_diffusion/best.pt
for seed in "${SEEDS[@]}"; do
  for mode in pss full; do
    .venv/bin/pss train diffusion-can-$mode-cpu --checkpoint "$CK" --seed "$seed" \
      --total-env-steps 60000 --eval-every 30000 --eval-episodes 100 --eval-base \
      --run-dir "runs/can_study/$mode-s$seed" --no-progress
  done
done
.venv/bin/python scripts/study_table.py runs/can_study --figure docs/can_study.png > docs/can_study.md
cat docs/can_study.md
