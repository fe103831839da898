#!/usr/bin/env bash
# A robot session on the built-in visual Fetch flow base (docs/visual.md: it reads 64x64 frames
# of external_camera_0 and the robot's proprioception, never the block's state), run locally:
# the simulated robot renders its camera, SAC observes the state and the base's frozen image
# features of each frame (preset flow-fetch-pick-place-visual-pss), 300 ms latency on a virtual
# clock. Then the frozen base and the adapted policy are deployed asynchronously on the same
# scenes, with temporal aggregation on and off. Tables and figure -> docs/robot/visual/s<SEED>/;
# scripts/visual_sessions_table.py puts the seeds side by side (docs/robot/visual.md).
# The base's chunks hold 4 actions, so the blocks do too (--waypoints-per-block 4); the warm-up
# is counted in blocks (WARMUP, 60: about five episodes of prior noise).
#   scripts/visual_session.sh   env: EPISODES (100), WARMUP (60), TRIALS (50), SEED (0),
#                               TRIAL_SEED (7 + SEED: each session's trials face their own scenes)
set -euo pipefail
cd "$(dirname "$0")/.."
EPISODES=${EPISODES:-100}
WARMUP=${WARMUP:-60}
TRIALS=${TRIALS:-50}
SEED=${SEED:-0}
TRIAL_SEED=${TRIAL_SEED:-$((7 + SEED))}
RUN=runs/robot/visual-s$SEED
OUT=docs/robot/visual/s$SEED
PSS=.venv/bin/pss
export MUJOCO_GL=${MUJOCO_GL:-egl}
BASE=src/pss/assets/bases/fetch-pick-place_flow_visual.pt
SIM=(--sim fetch-pick-place --latency-s 0.3 --virtual-clock --no-progress)
$PSS robot train "${SIM[@]}" --checkpoint "$BASE" --preset flow-fetch-pick-place-visual-pss \
  --waypoints-per-block 4 --warmup-blocks "$WARMUP" --episodes "$EPISODES" --seed "$SEED" --run-dir "$RUN"
for agg in aggregate no-aggregate; do
  $PSS robot deploy --base "${SIM[@]}" --checkpoint "$BASE" --episodes "$TRIALS" --seed "$TRIAL_SEED" --"$agg" --out "$RUN/deploy-base-$agg"
  $PSS robot deploy "$RUN" "${SIM[@]}" --episodes "$TRIALS" --seed "$TRIAL_SEED" --"$agg" --out "$RUN/deploy-$agg"
done
rm -rf "$RUN/deploy" && cp -r "$RUN/deploy-aggregate" "$RUN/deploy"  # what pss robot report shows
$PSS robot report "$RUN"
mkdir -p "$OUT"
cp "$RUN/timing.png" "$RUN/timing.json" "$RUN/config.json" "$RUN/spectrum.json" "$OUT/"
for d in deploy-base-aggregate deploy-base-no-aggregate deploy-aggregate deploy-no-aggregate; do
  cp "$RUN/$d/deploy.json" "$OUT/$d.json"
  grep '"event": "label"' "$RUN/$d/deploy.jsonl" > "$OUT/$d-labels.jsonl"  # the per-trial labels behind the paired tests
done
.venv/bin/python scripts/robot_session_table.py "$RUN" > "$OUT/session.md"
cat "$OUT/session.md"
