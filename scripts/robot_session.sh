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
.venv/bin/python - "$RUN" "$EPISODES" "$TRIALS" <<'PY'
import json, sys
from pathlib import Path
run, episodes, trials = Path(sys.argv[1]), sys.argv[2], sys.argv[3]
d = {k: json.loads((run / k / "deploy.json").read_text()) for k in
     ("deploy-base-aggregate", "deploy-base-no-aggregate", "deploy-aggregate", "deploy-no-aggregate")}
t = json.loads((run / "timing.json").read_text())
cfg = json.loads((run / "config.json").read_text())
H = cfg["generator"].get("horizon", "?")
def row(name, x):
    return (f"| {name} | {'on' if x['aggregate'] else 'off (newest chunk)'} | {x['successes']}/{x['episodes']} = {x['success_rate']:.2f} | "
            f"[{x['ci_low']:.2f}, {x['ci_high']:.2f}] | {x['mean_ess']:.2f} | {x['idle_gaps']} | {x['episodes_without_motion']} | "
            f"{x['mean_squared_jerk']:.4f} | {x['timeouts']} |")
rows = [
    f"Simulated Fetch pick-and-place robot, built-in diffusion base with chunks of H = {H}, 200 ms waypoints, "
    f"300 ± 50 ms model latency, one query in flight, {trials} asynchronous trials per row (virtual clock, trial seed 7):",
    "",
    "| policy | temporal aggregation | success | 95% Wilson CI | mean ESS | idle gaps | episodes without motion | mean squared jerk | timeouts retried |",
    "|---|---|---|---|---|---|---|---|---|",
    row("frozen base, prior noise", d["deploy-base-aggregate"]),
    row("frozen base, prior noise", d["deploy-base-no-aggregate"]),
    row(f"SAC + PSS (k = 8) after {t['episodes']} training episodes", d["deploy-aggregate"]),
    row(f"SAC + PSS (k = 8) after {t['episodes']} training episodes", d["deploy-no-aggregate"]),
    "",
    "Mean squared jerk: the third difference of the executed normalized commands (gripper excluded) per control step, "
    "squared and averaged over steps, dimensions and episodes.",
    "",
    f"Training session (`pss robot train --sim fetch-pick-place --virtual-clock --episodes {episodes}`, five-waypoint "
    f"blocks): {t['episodes']} episodes ({t['aborted']} aborted), {t['queries']:,} training queries, "
    f"{t['wall_s'] / 3600:.1f} h on the virtual clock: interaction {t['interaction_s'] / 3600:.1f} h "
    f"(motion {t['interaction']['motion_s'] / 3600:.1f} h, settling {t['interaction']['settling_s'] / 3600:.1f} h, "
    f"inference {t['interaction']['inference_s'] / 3600:.1f} h), reset + learning {t['reset_and_learning_s'] / 3600:.1f} h; "
    f"SAC updates {1e3 * t['mean_update_s_per_reset']:.0f} ms per reset on average, added wait {t['added_wait_s']:.1f} s in all.",
]
Path("docs/robot/session.md").write_text("\n".join(rows) + "\n")
print("\n".join(rows))
PY
.venv/bin/python scripts/fill_docs.py
