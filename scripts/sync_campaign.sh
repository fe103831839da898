#!/usr/bin/env bash
# Copy a campaign clone's sweep summaries into this checkout's docs/campaign (what the campaign
# commits: configs, evals.csv, metrics.jsonl, spectra, figures, status; never replay,
# checkpoints, TensorBoard files, logs or locks, which docs/campaign/.gitignore also keeps out).
#   scripts/sync_campaign.sh /work/campaign/docs/campaign/can-flow-diagnosis
# Run by run: each run folder of the clone replaces its copy here (--delete inside it), and runs
# the clone does not have are kept (a sweep may run its seeds from several clones). The sweep's
# sweep.json is copied only where this checkout has none yet; status.json is merged, the
# clone's entries replacing this checkout's for the runs it has.
set -euo pipefail
cd "$(dirname "$0")/.."
src="${1:?the sweep folder of the campaign clone}"
dst="docs/campaign/$(basename "$src")"
mkdir -p "$dst"
for run in "$src"/*/; do
  name=$(basename "$run")
  [ "$name" = base-evals ] && continue
  rsync -a --delete --exclude checkpoints/ --exclude tb/ --exclude log.txt --exclude .lock \
    --exclude "*.tmp" "$run" "$dst/$name/"
done
if [ -f "$src/sweep.json" ] && [ ! -f "$dst/sweep.json" ]; then cp "$src/sweep.json" "$dst/"; fi
if [ -f "$src/status.json" ]; then
  python3 - "$src/status.json" "$dst/status.json" <<'PY'
import json, os, sys
src, dst = sys.argv[1], sys.argv[2]
merged = json.load(open(dst)) if os.path.exists(dst) else {}
merged.update(json.load(open(src)))
with open(dst + ".tmp", "w") as f:
    json.dump(merged, f, indent=2)
os.replace(dst + ".tmp", dst)
PY
fi
# base_by_eval-s*.csv is measured in this checkout after a run (scripts/base_by_evaluation.py)
echo "synced the runs of $src -> $dst"
