#!/usr/bin/env bash
# A robot session against the pi0-layout stand-in of docs/remote-policies.md: a server that
# behaves as a stock openpi pi0 server with DSRL's noise patch (LIBERO keys, noise and actions
# [50, 32], metadata {}), around the built-in visual Fetch flow base, reached through the shipped
# map fetch-pi0-libero. PSS probes it with the sketch (N x directions = 4 D at D = 1600), trains
# on the simulated Fetch camera robot at 300 ms latency on a virtual clock, then deploys the
# frozen base and the adapted policy asynchronously through the same server, with temporal
# aggregation on and off, on the same scenes. Tables and figure -> docs/robot/pi0-standin/.
# The warm-up is counted in blocks (WARMUP, 60: about five episodes of prior noise); the
# preset's own, 300 vector steps x 4 envs = 1,200 blocks, would outlast a short session.
#   scripts/pi0_standin_session.sh   env: EPISODES (100), WARMUP (60), TRIALS (50), SEED (0), PORT (8790)
set -euo pipefail
cd "$(dirname "$0")/.."
EPISODES=${EPISODES:-100}
WARMUP=${WARMUP:-60}
TRIALS=${TRIALS:-50}
SEED=${SEED:-0}
PORT=${PORT:-8790}
RUN=runs/robot/pi0-standin-s$SEED
OUT=docs/robot/pi0-standin
PSS=.venv/bin/pss
export MUJOCO_GL=${MUJOCO_GL:-egl}
$PSS serve --layout pi0-libero --checkpoint src/pss/assets/bases/fetch-pick-place_flow_visual.pt \
  --task fetch-pick-place --family flow --port "$PORT" &
SERVER=$!
trap 'kill $SERVER 2>/dev/null || true' EXIT
SERVED=(--sim fetch-pick-place --server "ws://127.0.0.1:$PORT" --obs-map fetch-pi0-libero --latency-s 0.3 --virtual-clock --no-progress)
$PSS robot train "${SERVED[@]}" --probe-method sketch --probe-directions 100 \
  --waypoints-per-block 4 --warmup-blocks "$WARMUP" --inference-timeout-s 10 --episodes "$EPISODES" --seed "$SEED" --run-dir "$RUN"
for agg in aggregate no-aggregate; do
  $PSS robot deploy --base "${SERVED[@]}" --family flow --episodes "$TRIALS" --seed 7 --"$agg" --out "$RUN/deploy-base-$agg"
  $PSS robot deploy "$RUN" "${SERVED[@]}" --episodes "$TRIALS" --seed 7 --"$agg" --out "$RUN/deploy-$agg"
done
cp -r "$RUN/deploy-aggregate" "$RUN/deploy"  # what pss robot report shows
$PSS robot report "$RUN"
mkdir -p "$OUT"
cp "$RUN/timing.png" "$RUN/timing.json" "$RUN/config.json" "$RUN/spectrum.json" "$OUT/"
for d in deploy-base-aggregate deploy-base-no-aggregate deploy-aggregate deploy-no-aggregate; do
  cp "$RUN/$d/deploy.json" "$OUT/$d.json"
  grep '"event": "label"' "$RUN/$d/deploy.jsonl" > "$OUT/$d-labels.jsonl"  # the per-trial labels behind the paired tests
done
.venv/bin/python scripts/robot_session_table.py "$RUN" > "$OUT/session.md"
cat "$OUT/session.md"
