#!/usr/bin/env bash
# Copy a campaign clone's sweep summaries into this checkout's docs/campaign (what the campaign
# commits: configs, evals.csv, metrics.jsonl, spectra, figures, status; never replay,
# checkpoints, TensorBoard files, logs or locks, which docs/campaign/.gitignore also keeps out).
#   scripts/sync_campaign.sh /work/campaign/docs/campaign/can-flow-diagnosis
set -euo pipefail
cd "$(dirname "$0")/.."
src="${1:?the sweep folder of the campaign clone}"
dst="docs/campaign/$(basename "$src")"
mkdir -p "$dst"
rsync -a --delete --exclude checkpoints/ --exclude tb/ --exclude log.txt --exclude .lock \
  --exclude base-evals/ --exclude "*.tmp" --exclude "base_by_eval-s*.csv" "$src/" "$dst/"
# base_by_eval-s*.csv is measured in this checkout after a run (scripts/base_by_evaluation.py): excluded, so --delete keeps it
echo "synced $src -> $dst"
