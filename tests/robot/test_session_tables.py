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


def deployment(folder: Path, seed: int, wins: list[bool]) -> Path:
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
    for i, w in enumerate(wins):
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
    d = deployment(tmp_path / "dep", 101, [True, False, True])
    script("robot_trials").main(d, tmp_path / "out" / "deploy-base-aggregate")
    rows = [
        json.loads(x)
        for x in (tmp_path / "out" / "deploy-base-aggregate.jsonl").read_text().splitlines()
    ]
    assert [r["outcome"] for r in rows] == ["success", "failure", "success"]
    assert rows[1] == {
        "trial": 1,
        "scene": {"trial_seed": 101, "episode": 1},
        "outcome": "failure",
        "waypoints": 50,
        "latency_window_s": 0.3,
    }
    assert json.loads((tmp_path / "out" / "deploy-base-aggregate.json").read_text())["seed"] == 101


def test_the_sessions_table_recomputes_the_cells_from_the_trials(tmp_path):
    trials = script("robot_trials")
    root = tmp_path / "sessions"
    # seed 0: adapted solves 6 scenes the base failed and fails 1 it solved; seed 1: 4 and 2
    plan = {
        0: ([True] * 2 + [False] * 8, [True, False] + [True] * 6 + [False] * 2),
        1: ([True] * 4 + [False] * 6, [True, True, False, False] + [True] * 4 + [False] * 2),
    }
    for seed, (base, adapted) in plan.items():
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
        for name, wins in (
            ("deploy-base-aggregate", base),
            ("deploy-overlap-aggregate", adapted),
            ("deploy-overlap-no-aggregate", adapted[::-1]),
            ("deploy-no-overlap-aggregate", adapted),
        ):
            trials.main(deployment(tmp_path / "raw" / f"{seed}-{name}", 100 + seed, wins), d / name)
    md = script("robot_sessions_table").main(root)
    # per seed: (adapted - frozen), only adapted / only frozen, and the McNemar p of those cells
    assert "| 0 | 2/10 = 0.20" in md and "| 7/10 = 0.70" in md and "| +0.50 | 6 / 1 |" in md
    assert "| 1 | 4/10 = 0.40" in md and "| +0.20 | 4 / 2 |" in md
    assert "10/10 |" in md  # the control acted the same on every scene
    m, lo, hi, p = paired_t([0.5, 0.2])
    assert f"{m:+.3f} [{lo:+.3f}, {hi:+.3f}] (paired t 95 %, n = 2 seeds; p = {p:.3g})" in md
    # pooled: 10 scenes only adapted, 3 only frozen, over 20 scenes; the binomial p of 10 vs 3
    from scipy.stats import binomtest

    assert (
        "Pooled over the 20 scenes" in md
        and "10 scenes only the adapted policy solved, 3 only" in md
    )
    assert f"McNemar p = {binomtest(10, 13, 0.5).pvalue:.3g}" in md
    # an interval over 2 seeds that spans 0 and a pooled p of 0.09: computed, not written
    assert "**not distinguishable**" in md


@pytest.mark.parametrize("diffs,want", [([0.4, 0.4], (0.4, 0.4, 0.4)), ([0.3], (0.3, None, None))])
def test_paired_t_without_spread_or_pairs_gives_no_interval(diffs, want):
    m, lo, hi, p = paired_t(diffs)
    assert m == pytest.approx(want[0])
    if want[1] is None:
        assert lo != lo and hi != hi  # NaN: one pair has no interval
    else:
        assert lo == hi == pytest.approx(want[1])
    assert p != p  # no t-test without spread
