"""Scripted demonstrations: every task's expert succeeds, output layout, resume, operators."""

import json

import numpy as np
import pytest

from pss.cli import main
from pss.data.npz import load_dataset
from pss.scripted.collect import DemosConfig, collect_demos
from pss.scripted.operators import OPERATORS, OUNoise
from pss.envs import TASKS

pytest.importorskip("robosuite", reason="needs the robomimic extra (robosuite)")
pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")


def test_six_operators_two_per_skill():
    skills = [op.skill for op in OPERATORS]
    assert len(OPERATORS) == 6 and all(skills.count(s) == 2 for s in ("better", "okay", "worse"))


def test_ou_noise_is_stationary_with_the_given_std():
    n = OUNoise(3, 0.2, 0.8, np.random.default_rng(0))
    xs = np.array([n() for _ in range(20000)])
    assert abs(xs.std() - 0.2) < 0.01
    assert abs(np.corrcoef(xs[1:, 0], xs[:-1, 0])[0, 1] - 0.8) < 0.03


@pytest.mark.parametrize("task", list(TASKS))
def test_pss_demos_smoke(task, tmp_path, capsys):
    out = tmp_path / task
    rc = main(["demos", "--task", task, "--out", str(out), "--episodes", "2", "--no-progress"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["demonstrations"] == 2
    assert {"better_1", "worse_2"} <= set(summary["operators"])
    ds = load_dataset(out, val_split=0)
    assert ds.train.n_traj == 2 and ds.obs_dim == TASKS[task].obs_dim
    assert (out / "demos.json").exists() and (out / "normalization.npz").exists()


def test_demos_resume_and_reproduce(tmp_path):
    cfg = DemosConfig(task="fetch-push", out=tmp_path / "a", episodes=6, progress=False, seed=4)
    s1 = collect_demos(cfg)
    s2 = collect_demos(cfg)  # rerun: nothing new to do, same result
    assert s1 == s2
    s3 = collect_demos(
        DemosConfig(task="fetch-push", out=tmp_path / "b", episodes=6, progress=False, seed=4)
    )
    a = np.load(tmp_path / "a" / "train.npz")["actions"]
    b = np.load(tmp_path / "b" / "train.npz")["actions"]
    np.testing.assert_array_equal(a, b)
    assert s3["attempts"] == s1["attempts"]
    from pss.errors import PSSError

    with pytest.raises(PSSError, match="different settings"):
        collect_demos(
            DemosConfig(task="fetch-push", out=tmp_path / "a", episodes=7, progress=False, seed=4)
        )
