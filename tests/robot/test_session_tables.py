"""scripts/robot_trials.py keeps one record per trial of a deployment, and
scripts/robot_sessions_table.py recomputes the per-seed and pooled comparisons from those
records alone (McNemar cells, the paired interval over seeds, the computed verdict)."""

import importlib.util
import json
from pathlib import Path

import pytest

from pss.utils.stats import paired_t

ROOT = Path(__file__).resolve().parents[2]


def script(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def deployment(folder: Path, seed: int, wins: list[bool], first_episode: int = 0) -> Path:
    """A deploy folder as `pss robot deploy` leaves it: deploy.json and a deploy.jsonl whose
    per-chunk events surround one label per trial."""
    folder.mkdir(parents=True)
    (folder / "deploy.json").write_text(
        json.dumps(
            {
                "episodes": len(wins),
                "latency_s": 0.3,
                "waypoint_s": 0.2,
                "clock": "virtual",
                "seed": seed,
            }
        )
    )
    lines = []
    for i, w in enumerate(wins, start=first_episode):
        lines.append({"event": "episode", "episode": i})
        lines.append({"event": "drop_points", "chunk": i, "n": 2})
        lines.append(
            {
                "event": "label",
                "episode": i,
                "outcome": "success" if w else "failure",
                "waypoints": 20 if w else 50,
                "latency_window_s": 0.3,
            }
        )
    (folder / "deploy.jsonl").write_text(
        "".join(json.dumps(x) + "\n" for x in lines) + '{"event": "lab'  # a line cut by a kill
    )
    return folder


def test_trials_keep_scene_outcome_steps_and_latency(tmp_path):
    d = deployment(tmp_path / "dep", 101, [True, False, True], first_episode=4)
    script("robot_trials").main(d, tmp_path / "out" / "deploy-base-aggregate")
    rows = [
        json.loads(x)
        for x in (tmp_path / "out" / "deploy-base-aggregate.jsonl").read_text().splitlines()
    ]
    assert [r["outcome"] for r in rows] == ["success", "failure", "success"]
    assert rows[1] == {  # the episode index, not the line's
        "trial": 5,
        "scene": {"trial_seed": 101, "episode": 5},
        "outcome": "failure",
        "waypoints": 50,
        "latency_window_s": 0.3,
    }
    assert json.loads((tmp_path / "out" / "deploy-base-aggregate.json").read_text())["seed"] == 101


def sessions(root: Path, raw: Path, plan: dict) -> None:
    """Committed records of scripts/robot_session.sh for ``plan``: seed -> the trial outcomes of
    (frozen base, adapted, adapted without aggregation, adapted no-overlap control)."""
    for seed, arms in plan.items():
        d = root / f"s{seed}"
        d.mkdir(parents=True)
        (d / "config-overlap.json").write_text(
            json.dumps(
                {
                    "train": {"family": "flow", "k": 8},
                    "robot": {"episodes": 141, "warmup_blocks": 50, "waypoints_per_block": 5},
                    "generator": {"horizon": 8},
                }
            )
        )
        (d / "timing-overlap.json").write_text(
            json.dumps(
                {
                    "episodes": 141,
                    "queries": 1000,
                    "wall_s": 7200,
                    "interaction_s": 3600,
                    "reset_and_learning_s": 3600,
                }
            )
        )
        names = (
            "deploy-base-aggregate",
            "deploy-overlap-aggregate",
            "deploy-overlap-no-aggregate",
            "deploy-no-overlap-aggregate",
        )
        for name, wins in zip(names, arms, strict=True):
            # the records are written in another order than the trials ran: matched by trial
            folder = deployment(raw / f"{seed}-{name}", 100 + seed, wins)
            script("robot_trials").main(folder, d / name)
            lines = (d / f"{name}.jsonl").read_text().splitlines()
            (d / f"{name}.jsonl").write_text("\n".join(lines[::-1]) + "\n")


T, F = True, False


def test_the_sessions_table_recomputes_the_cells_from_the_trials(tmp_path):
    root = tmp_path / "sessions"
    # seed 0: adapted solves 6 scenes the base failed and fails 1 it solved; seed 1: 4 and 2
    base0, ad0 = [T] * 2 + [F] * 8, [T, F] + [T] * 6 + [F] * 2
    base1, ad1 = [T] * 4 + [F] * 6, [T, T, F, F] + [T] * 4 + [F] * 2
    plan = {
        0: (base0, ad0, [T] * 3 + [F] * 7, ad0[:-1] + [T]),  # the control differs on scene 9
        1: (base1, ad1, [F] * 10, ad1),
    }
    sessions(root, tmp_path / "raw", plan)
    md = script("robot_sessions_table").main(root)
    # whole rows: each column its own policy; the McNemar p of 6 vs 1 and of 4 vs 2 (scipy)
    assert (
        "| 0 | 2/10 = 0.20 [0.06, 0.51] | 7/10 = 0.70 [0.40, 0.89] | 3/10 = 0.30 [0.11, 0.60] | "
        "8/10 = 0.80 [0.49, 0.94] | 9/10 | +0.50 | 6 / 1 | 0.125 |"
    ) in md
    assert (
        "| 1 | 4/10 = 0.40 [0.17, 0.69] | 6/10 = 0.60 [0.31, 0.83] | 0/10 = 0.00 [0.00, 0.28] | "
        "6/10 = 0.60 [0.31, 0.83] | 10/10 | +0.20 | 4 / 2 | 0.688 |"
    ) in md
    # over seeds: the paired t of (0.5, 0.2), values from scipy (t(1) = 12.706)
    assert "+0.350 [-1.556, +2.256] (paired t 95 %, n = 2 seeds; p = 0.258)" in md
    # pooled: 10 scenes only adapted, 3 only frozen, over 20 scenes; binomial p of 10 vs 3
    assert "Pooled over the 20 scenes: frozen 6/20" in md and "adapted 13/20" in md
    assert (
        "10 scenes only the adapted policy solved, 3 only the frozen base, exact McNemar p = 0.0923"
        in md
    )
    assert "**not distinguishable**" in md
    # aggregation: adapted on 13/20 vs off 3/20; scenes only on / only off
    assert (
        "on 13/20 = 0.65 [0.43, 0.82], off 3/20 = 0.15 [0.05, 0.36]; 11 scenes only on solved, 1 only off"
        in md
    )


def test_the_verdict_reads_the_data(tmp_path):
    root = tmp_path / "sessions"
    # three seeds, each adapted solving 8 more of 10 scenes and losing none
    plan = {s: ([T] + [F] * 9, [T] * 9 + [F], [T] * 9 + [F], [T] * 9 + [F]) for s in (0, 1, 2)}
    plan[2] = ([T] * 2 + [F] * 8, [T] * 9 + [F], [T] * 9 + [F], [T] * 9 + [F])  # +0.7 here
    sessions(root, tmp_path / "raw", plan)
    md = script("robot_sessions_table").main(root)
    assert "**adapted above frozen**" in md
    plan = {s: (a, b, c, d) for s, (b, a, c, d) in plan.items()}  # the two swapped
    root2 = tmp_path / "swapped"
    sessions(root2, tmp_path / "raw2", plan)
    assert "**adapted below frozen**" in script("robot_sessions_table").main(root2)


@pytest.mark.parametrize("diffs,want", [([0.4, 0.4], (0.4, 0.4, 0.4)), ([0.3], (0.3, None, None))])
def test_paired_t_without_spread_or_pairs_gives_no_interval(diffs, want):
    m, lo, hi, p = paired_t(diffs)
    assert m == pytest.approx(want[0])
    if want[1] is None:
        assert lo != lo and hi != hi  # NaN: one pair has no interval
    else:
        assert lo == hi == pytest.approx(want[1])
    assert p != p  # no t-test without spread
