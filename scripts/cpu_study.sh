#!/usr/bin/env bash
# CPU-scale study (issue 4, item 9): PSS (k=8) against full latent on the built-in Fetch
# pick-and-place diffusion base, same seeds and budget, 100-episode evaluations; then the table
# docs/cpu_study.md and the figure docs/cpu_study.png.  Resumable (each run resumes).
#   scripts/cpu_study.sh [SEEDS...]   (default: 0 1)
set -euo pipefail
cd "$(dirname "$0")/.."
SEEDS=("$@"); [ ${#SEEDS[@]} -eq 0 ] && SEEDS=(0 1)
for seed in "${SEEDS[@]}"; do
  for mode in pss full; do
    .venv/bin/pss train diffusion-fetch-pick-place-$mode --seed "$seed" --eval-base \
      --run-dir "runs/cpu_study/$mode-s$seed" --no-progress
  done
done
.venv/bin/python scripts/study_table.py runs/cpu_study > docs/cpu_study.md
cat docs/cpu_study.md
