#!/usr/bin/env bash
# A full simulated robot session: PSS training on the simulated Fetch pick-and-place robot on a
# virtual clock (the shipped long-chunk base, five-waypoint blocks), then asynchronous deployment
# of the frozen base and of the adapted policy, 100 trials each at 300 ms latency, each with
# temporal aggregation on and off (the ablation: the newest chunk only), and the session's
# timing figure. Tables and figure -> docs/robot/.
#   scripts/robot_session.sh   env: EPISODES (400), TRIALS (100), SEED (0)
set -euo pipefail
cd "$(dirname "$0")/.."
EPISODES=${EPISODES:-400}
TRIALS=${TRIALS:-100}
SEED=${SEED:-0}
RUN=runs/robot/fetch-session-s$SEED
PSS=.venv/bin/pss
$PSS robot train --sim fetch-pick-place --virtual-clock --episodes "$EPISODES" --seed "$SEED" --run-dir "$RUN" --no-progress
for agg in aggregate no-aggregate; do
  $PSS robot deploy --base --sim fetch-pick-place --virtual-clock --episodes "$TRIALS" --seed 7 --"$agg" --out "$RUN/deploy-base-$agg"
  $PSS robot deploy "$RUN" --sim fetch-pick-place --virtual-clock --episodes "$TRIALS" --seed 7 --"$agg" --out "$RUN/deploy-$agg"
done
cp -r "$RUN/deploy-aggregate" "$RUN/deploy"  # what pss robot report shows
$PSS robot report "$RUN"
mkdir -p docs/robot
cp "$RUN/timing.png" "$RUN/timing.json" "$RUN/config.json" docs/robot/
for d in deploy-base-aggregate deploy-base-no-aggregate deploy-aggregate deploy-no-aggregate; do
  cp "$RUN/$d/deploy.json" "docs/robot/$d.json"
done
.venv/bin/python scripts/robot_session_table.py "$RUN" > docs/robot/session.md
cat docs/robot/session.md
.venv/bin/python scripts/fill_docs.py
