#!/usr/bin/env bash
# A full simulated robot session (issue 10): PSS training on the simulated Fetch pick-and-place
# robot on a virtual clock, then asynchronous deployment of the frozen base and of the adapted
# policy, 100 trials each, and the session's timing figure. Tables and figure -> docs/robot/.
#   scripts/robot_session.sh   env: EPISODES (400), TRIALS (100), SEED (0)
set -euo pipefail
cd "$(dirname "$0")/.."
EPISODES=${EPISODES:-400}
TRIALS=${TRIALS:-100}
SEED=${SEED:-0}
RUN=runs/robot/fetch-session-s$SEED
PSS=.venv/bin/pss
$PSS robot train --sim fetch-pick-place --virtual-clock --episodes "$EPISODES" --seed "$SEED" --run-dir "$RUN"
$PSS robot deploy --base --sim fetch-pick-place --virtual-clock --episodes "$TRIALS" --seed 7 --out "$RUN/deploy-base"
$PSS robot deploy "$RUN" --sim fetch-pick-place --virtual-clock --episodes "$TRIALS" --seed 7
$PSS robot report "$RUN"
mkdir -p docs/robot
cp "$RUN/timing.png" "$RUN/timing.json" docs/robot/
cp "$RUN/deploy-base/deploy.json" docs/robot/deploy_base.json
cp "$RUN/deploy/deploy.json" docs/robot/deploy_adapted.json
cp "$RUN/robot.json" docs/robot/robot.json
.venv/bin/python - "$RUN" <<'PY'
import json, sys
from pathlib import Path
run = Path(sys.argv[1])
b = json.loads((run / "deploy-base" / "deploy.json").read_text())
a = json.loads((run / "deploy" / "deploy.json").read_text())
t = json.loads((run / "timing.json").read_text())
rows = [
    "| policy on the simulated Fetch robot | success | 95% Wilson CI | idle gaps | mean ESS |",
    "|---|---|---|---|---|",
    f"| frozen diffusion base, prior noise | {b['successes']}/{b['episodes']} = {b['success_rate']:.2f} | [{b['ci_low']:.2f}, {b['ci_high']:.2f}] | {b['idle_gaps']} | {b['mean_ess']:.2f} |",
    f"| SAC + PSS (k = 8) after {t['episodes']} training episodes | {a['successes']}/{a['episodes']} = {a['success_rate']:.2f} | [{a['ci_low']:.2f}, {a['ci_high']:.2f}] | {a['idle_gaps']} | {a['mean_ess']:.2f} |",
    "",
    f"Training session: {t['episodes']} episodes ({t['aborted']} aborted), {t['queries']:,} training queries, "
    f"{t['wall_s'] / 3600:.1f} h on the virtual clock: interaction {t['interaction_s'] / 3600:.1f} h "
    f"(motion {t['interaction']['motion_s'] / 3600:.1f} h, settling {t['interaction']['settling_s'] / 3600:.1f} h, "
    f"inference {t['interaction']['inference_s'] / 3600:.1f} h), reset + learning {t['reset_and_learning_s'] / 3600:.1f} h; "
    f"SAC updates {1e3 * t['mean_update_s_per_reset']:.0f} ms per reset on average, added wait {t['added_wait_s']:.1f} s in all.",
]
Path("docs/robot/session.md").write_text("\n".join(rows) + "\n")
print("\n".join(rows))
PY
