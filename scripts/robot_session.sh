#!/usr/bin/env bash
# Simulated robot sessions at the paper's budget, over seeds: for each session seed, PSS training
# on the simulated Fetch pick-and-place robot on a virtual clock (the shipped long-chunk base,
# five-waypoint blocks, EPISODES training episodes) with reset-time learning (overlap) and the
# overlap-disabled timing control (--no-overlap, everything else equal), then TRIALS asynchronous
# deployment trials at 300 ms latency of the frozen base and of each adapted policy, with temporal
# aggregation on and off. Then each session's timing, the overlap comparison paired by seed, and
# the tables (docs/robot/sessions.md, docs/robot/sessions/s<SEED>/).
#   scripts/robot_session.sh   env: EPISODES (141), TRIALS (100), SEEDS ("0 1 2")
# Resumable: a training session resumes from its checkpoint (a finished one does nothing), and a
# deployment whose deploy.json says it finished is kept.
# The trials of seed S use the trial seed 100 + S: every deployment of one session seed faces the
# same scenes (paired by scene), and each seed faces other scenes.
set -euo pipefail
cd "$(dirname "$0")/.."
EPISODES=${EPISODES:-141}
TRIALS=${TRIALS:-100}
SEEDS=${SEEDS:-0 1 2}
PSS=${PSS:-.venv/bin/pss}
PY=${PY:-.venv/bin/python}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
DOCS=docs/robot/sessions

finished() { # deploy.json exists and records no stop
  [ -f "$1/deploy.json" ] && $PY -c "import json,sys; sys.exit('stopped' in json.load(open('$1/deploy.json')))"
}

deploy() { # OUT, then the deploy arguments
  local out=$1; shift
  finished "$out" || $PSS robot deploy "$@" --sim fetch-pick-place --virtual-clock --episodes "$TRIALS" \
    --out "$out" --no-progress
}

ON=() OFF=()
for SEED in $SEEDS; do
  TRIAL_SEED=$((100 + SEED))
  R=runs/robot/sessions/s$SEED
  for arm in overlap no-overlap; do
    $PSS robot train --sim fetch-pick-place --virtual-clock --episodes "$EPISODES" --seed "$SEED" \
      --"$arm" --run-dir "$R/$arm" --no-progress
  done
  for agg in aggregate no-aggregate; do
    deploy "$R/deploy-base-$agg" --base --seed "$TRIAL_SEED" --"$agg"
    for arm in overlap no-overlap; do
      deploy "$R/$arm/deploy-$agg" "$R/$arm" --seed "$TRIAL_SEED" --"$agg"
    done
  done
  for arm in overlap no-overlap; do
    rm -rf "$R/$arm/deploy" && cp -r "$R/$arm/deploy-aggregate" "$R/$arm/deploy"  # what the report shows
  done
  ON+=("$R/overlap") OFF+=("$R/no-overlap")
  # the committed record of this seed: configs, timing, every deployment's summary and trials
  D=$DOCS/s$SEED
  mkdir -p "$D"
  $PSS robot report "$R/overlap" "$R/no-overlap" > /dev/null
  for arm in overlap no-overlap; do
    cp "$R/$arm/config.json" "$D/config-$arm.json"
    cp "$R/$arm/timing.json" "$D/timing-$arm.json"
    cp "$R/$arm/updates.jsonl" "$D/updates-$arm.jsonl"
    for agg in aggregate no-aggregate; do
      $PY scripts/robot_trials.py "$R/$arm/deploy-$agg" "$D/deploy-$arm-$agg"
    done
  done
  for agg in aggregate no-aggregate; do
    $PY scripts/robot_trials.py "$R/deploy-base-$agg" "$D/deploy-base-$agg"
  done
done
$PSS robot report "${ON[@]}" --control "${OFF[@]}" --out "$DOCS"
cp "${ON[0]}/timing.png" docs/robot/timing.png
$PY scripts/robot_sessions_table.py "$DOCS" > docs/robot/sessions.md
cat docs/robot/sessions.md
$PY scripts/fill_docs.py
