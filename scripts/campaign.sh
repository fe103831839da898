#!/usr/bin/env bash
# The CPU-scale campaign (issue 9): fetch-main, fetch-basis and fetch-k with 3 seeds each (and
# can-main when CAN=1), two runs at a time, then the report. Resumable: rerun the script and
# finished runs are skipped, killed ones resume. After each sweep the small summaries under
# docs/campaign/ are committed (checkpoints, replay and TensorBoard files stay out: .gitignore).
#   scripts/campaign.sh            env: WORKERS (2), SEEDS ("0 1 2"), CAN (0)
set -uo pipefail
cd "$(dirname "$0")/.."
WORKERS=${WORKERS:-2}
SEEDS=${SEEDS:-"0 1 2"}
SWEEPS=(fetch-main fetch-basis fetch-k)
[ "${CAN:-0}" = 1 ] && SWEEPS+=(can-main)
commit() {
  for _ in 1 2 3 4 5; do
    git add docs/campaign && git commit -q -m "$1" -- docs/campaign && return 0
    git diff --cached --quiet -- docs/campaign && return 0
    sleep 5
  done
}
for sw in "${SWEEPS[@]}"; do
  # shellcheck disable=SC2086
  .venv/bin/pss sweep "$sw" --seeds $SEEDS --workers "$WORKERS" --out "docs/campaign/$sw" --no-progress
  .venv/bin/pss report docs/campaign --out docs/campaign/report > /dev/null || true
  commit "Campaign: $sw summaries (seeds $SEEDS) and the regenerated report"
done
