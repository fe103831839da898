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
  --exclude base-evals/ --exclude '*.tmp' "$src/" "$dst/"
echo "synced $src -> $dst"
