"""A session's table from a session folder with four deployments (scripts/pi0_standin_session.sh
writes docs/robot/pi0-standin/session.md with it, scripts/visual_session.sh
docs/robot/visual/session.md; scripts/robot_sessions_table.py is the
multi-seed one of scripts/robot_session.sh): the four deployments
(frozen base and adapted policy, temporal aggregation on and off) on the same 100 scenes, their
paired comparisons, and the training session's timing.

    python scripts/robot_session_table.py RUN_DIR > OUT/session.md

The deployments share the trial seed, so episode i of each faces the same scene (the simulated
operator's scene seed depends only on the trial seed and i): comparisons are paired by scene,
with the exact McNemar test (a two-sided binomial test on the scenes where the two differ).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from pss.experiments.report.stats import sign_test

DEPLOYS = (
    "deploy-base-aggregate",
    "deploy-base-no-aggregate",
    "deploy-aggregate",
    "deploy-no-aggregate",
)


def outcomes(folder: Path) -> dict[int, bool]:
    """Episode -> success, from the deployment's event log."""
    out = {}
    for line in (folder / "deploy.jsonl").read_text().splitlines():
        r = json.loads(line)
        if r.get("event") == "label":
            out[int(r["episode"])] = r["outcome"] == "success"
    return out


def paired_row(name: str, a: dict[int, bool], b: dict[int, bool]) -> str:
    scenes = sorted(set(a) & set(b))
    only_a = sum(a[i] and not b[i] for i in scenes)
    only_b = sum(b[i] and not a[i] for i in scenes)
    both = sum(a[i] and b[i] for i in scenes)
    diff = (sum(a[i] for i in scenes) - sum(b[i] for i in scenes)) / max(len(scenes), 1)
    return (
        f"| {name} | {len(scenes)} | {diff:+.2f} | {both} | {only_a} | {only_b} | "
        f"{len(scenes) - both - only_a - only_b} | {sign_test(only_a, only_b):.3g} |"
    )


def main(run: Path) -> str:
    d = {k: json.loads((run / k / "deploy.json").read_text()) for k in DEPLOYS}
    o = {k: outcomes(run / k) for k in DEPLOYS}
    t = json.loads((run / "timing.json").read_text())
    cfg = json.loads((run / "config.json").read_text())
    H = cfg["generator"].get("horizon", "?")
    episodes = t["episodes"]
    trials = d["deploy-base-aggregate"]["episodes"]
    wpb = cfg["robot"]["waypoints_per_block"]
    train = cfg.get("train", {})
    server, obs_map = train.get("server"), train.get("obs_map")
    if server:  # a served base: what was steered, and how the session reached it
        base = (
            f"the base served at {server}"
            + (f" through the observation map {obs_map}" if obs_map else "")
            + f" (noise {cfg['generator'].get('noise_shape')}), chunks of H = {H}"
        )
        how = f" --server {server}" + (f" --obs-map {obs_map}" if obs_map else "")
    else:
        ck = str(cfg.get("checkpoint") or "")
        name = Path(ck).name if ck else ""
        # a shipped base by its file (the visual one reads a camera frame, not the state)
        kind = " visual" if name.endswith("_visual.pt") else ""
        base = f"built-in {train.get('family', 'diffusion')}{kind} base with chunks of H = {H}"
        how = f" --checkpoint {name}" if kind else ""

    def row(name: str, x: dict) -> str:
        agg = "on" if x["aggregate"] else "off (newest chunk)"
        return (
            f"| {name} | {agg} | {x['successes']}/{x['episodes']} = {x['success_rate']:.2f} | "
            f"[{x['ci_low']:.2f}, {x['ci_high']:.2f}] | {x['mean_ess']:.2f} | {x['idle_gaps']} | "
            f"{x['episodes_without_motion']} | {x['mean_squared_jerk']:.4f} | {x['timeouts']} |"
        )

    learned = [
        u for u, n in zip(t["update_s_per_reset"], t["updates_per_reset"], strict=True) if n > 0
    ]
    learned_mean = sum(learned) / max(len(learned), 1)
    adapted = f"SAC + PSS (k = {train.get('k', 8)}) after {episodes} training episodes"
    b = d["deploy-base-aggregate"]
    in_flight = "one query" if b["max_in_flight"] == 1 else f"{b['max_in_flight']} queries"
    rows = [
        f"Simulated Fetch pick-and-place robot, {base}, "
        f"{1e3 * b['waypoint_s']:.0f} ms waypoints, {1e3 * b['latency_s']:.0f} ± 50 ms model "
        f"latency, {in_flight} in flight, {trials} asynchronous trials per row on the same scenes "
        f"({b['clock']} clock, trial seed {b.get('seed', 7)}):",
        "",
        "| policy | temporal aggregation | success | 95% Wilson CI | mean ESS | idle gaps | "
        "episodes without motion | mean squared jerk | timeouts retried |",
        "|---|---|---|---|---|---|---|---|---|",
        row("frozen base, prior noise", d["deploy-base-aggregate"]),
        row("frozen base, prior noise", d["deploy-base-no-aggregate"]),
        row(adapted, d["deploy-aggregate"]),
        row(adapted, d["deploy-no-aggregate"]),
        "",
        "Mean squared jerk: the third difference of the executed normalized commands (gripper "
        "excluded) per control step, squared and averaged over steps, dimensions and episodes.",
        "",
        "Paired by scene (episode i of every row faces the same scene); p: exact McNemar test "
        "(two-sided binomial on the scenes where A and B differ):",
        "",
        "| A vs B | scenes | success A − B | both succeed | only A | only B | both fail | p |",
        "|---|---|---|---|---|---|---|---|",
        paired_row(
            "adapted vs frozen base (aggregation on)",
            o["deploy-aggregate"],
            o["deploy-base-aggregate"],
        ),
        paired_row(
            "adapted: aggregation on vs off", o["deploy-aggregate"], o["deploy-no-aggregate"]
        ),
        paired_row(
            "frozen base: aggregation on vs off",
            o["deploy-base-aggregate"],
            o["deploy-base-no-aggregate"],
        ),
        "",
        f"Training session (`pss robot train --sim fetch-pick-place{how} --virtual-clock --episodes "
        f"{episodes}`, {wpb}-waypoint blocks): {t['episodes']} episodes ({t['aborted']} aborted), "
        f"{t['queries']:,} training queries, {t['wall_s'] / 3600:.1f} h on the virtual clock: "
        f"interaction {t['interaction_s'] / 3600:.1f} h (motion "
        f"{t['interaction']['motion_s'] / 3600:.1f} h, settling "
        f"{t['interaction']['settling_s'] / 3600:.1f} h, inference "
        f"{t['interaction']['inference_s'] / 3600:.1f} h), reset + learning "
        f"{t['reset_and_learning_s'] / 3600:.1f} h; SAC updates {1e3 * learned_mean:.0f} ms on "
        f"average over the {len(learned)} resets that learned (the first {t['resets'] - len(learned)} "
        f"fill the warm-up), added wait {t['added_wait_s']:.1f} s in all.",
    ]
    return "\n".join(rows) + "\n"


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python scripts/robot_session_table.py RUN_DIR")
    sys.stdout.write(main(Path(sys.argv[1])))
