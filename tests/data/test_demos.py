"""Scripted demonstrations: every task's expert succeeds, output layout, resume, operators."""

import json

import numpy as np
import pytest

from pss.cli import main
from pss.data.npz import load_dataset
from pss.envs import TASKS
from pss.scripted.collect import DemosConfig, collect_demos
from pss.scripted.operators import OPERATORS, OUNoise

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
def test_pss_demos_meets_every_operators_quota(task, tmp_path, capsys):
    out = tmp_path / task
    rc = main(["demos", "--task", task, "--out", str(out), "--episodes", "2", "--no-progress"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    # 2 demos over 6 operators in order: quotas 1, 1, 0, 0, 0, 0
    quota = {op.name: int(i < 2) for i, op in enumerate(OPERATORS)}
    log = [json.loads(x) for x in open(out / ".parts" / "attempts.jsonl")]
    for name, q in quota.items():
        per = summary["operators"][name]
        assert per["successes"] == q, name
        assert sum(r["success"] for r in log if r["operator"] == name) == q, name
        if q == 0:
            assert per["attempts"] == 0, name  # a filled (or empty) quota takes no turns
    assert summary["attempts"] == len(log)
    ds = load_dataset(out, val_split=0)
    assert ds.train.n_traj == 2 and ds.obs_dim == TASKS[task].obs_dim
    lengths = sorted(r["length"] for r in log if r["success"])
    assert sorted(ds.train.traj_lengths.tolist()) == lengths


def test_demos_killed_midway_resume_to_the_uninterrupted_result(tmp_path, monkeypatch):
    import pss.scripted.collect as collect

    cfg = dict(task="fetch-push", episodes=6, progress=False, seed=4)
    full = collect_demos(DemosConfig(out=tmp_path / "full", **cfg))
    real = collect.run_episode
    calls = {"n": 0}

    def dying(*a, **k):
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(collect, "run_episode", dying)
    with pytest.raises(KeyboardInterrupt):
        collect_demos(DemosConfig(out=tmp_path / "part", **cfg))
    monkeypatch.setattr(collect, "run_episode", real)
    done_before = len(open(tmp_path / "part" / ".parts" / "attempts.jsonl").readlines())
    assert done_before == 3
    resumed = {"n": 0}

    def counting(*a, **k):
        resumed["n"] += 1
        return real(*a, **k)

    monkeypatch.setattr(collect, "run_episode", counting)
    part = collect_demos(DemosConfig(out=tmp_path / "part", **cfg))
    assert resumed["n"] == full["attempts"] - 3  # the resumed run only did what was left
    log = [json.loads(x)["attempt"] for x in open(tmp_path / "part" / ".parts" / "attempts.jsonl")]
    assert sorted(log) == list(range(full["attempts"]))  # no attempt counted twice
    assert part == full
    for key in ("states", "actions", "traj_lengths"):
        np.testing.assert_array_equal(
            np.load(tmp_path / "part" / "train.npz")[key],
            np.load(tmp_path / "full" / "train.npz")[key],
        )
    from pss.errors import PSSError

    with pytest.raises(PSSError, match="different settings"):
        collect_demos(DemosConfig(out=tmp_path / "full", **{**cfg, "episodes": 7}))


def test_demos_with_a_camera_record_the_frame_the_policy_saw_at_each_state(tmp_path):
    """The same collection with and without a camera: identical states and actions, and one
    frame per state, the first of each episode that episode's reset view."""
    from pss.envs import make_env
    from pss.errors import PSSError

    cam = "external_camera_0"
    cfg = dict(task="fetch-pick-place", episodes=2, progress=False, seed=1)
    plain = collect_demos(DemosConfig(out=tmp_path / "plain", **cfg))
    try:
        seen = collect_demos(DemosConfig(out=tmp_path / "cam", camera=cam, image_size=16, **cfg))
    except PSSError as e:
        if "MUJOCO_GL" in str(e):
            pytest.skip(f"no offscreen rendering here: {e}")
        raise
    for key in ("states", "actions", "traj_lengths"):
        np.testing.assert_array_equal(
            np.load(tmp_path / "cam" / "train.npz")[key],
            np.load(tmp_path / "plain" / "train.npz")[key],
        )
    frames = np.load(tmp_path / "cam" / "images.npz")[f"image.{cam}"]
    n = plain["transitions"]
    assert frames.shape == (n, 16, 16, 3) and frames.dtype == np.uint8
    assert seen["images"] == {"file": "images.npz", "feature": f"image.{cam}",
                              "shape": [n, 16, 16, 3]}  # fmt: skip
    log = [json.loads(x) for x in open(tmp_path / "cam" / ".parts" / "attempts.jsonl")]
    kept = sorted((r for r in log if r["success"]), key=lambda r: r["attempt"])
    env = make_env("fetch-pick-place", camera=cam, image_size=16)
    try:
        start = 0
        for rec in kept:  # replay each episode's recorded actions: every frame is its state's
            part = np.load(tmp_path / "cam" / ".parts" / f"attempt_{rec['attempt']:06d}.npz")
            o, _ = env.reset(seed=rec["seed"])
            for t, a in enumerate(part["actions"]):
                np.testing.assert_array_equal(frames[start + t], o[f"image.{cam}"], err_msg=str(t))
                o, *_ = env.step(a)
            assert not np.array_equal(frames[start], frames[start + rec["length"] - 1])  # it moved
            start += rec["length"]
    finally:
        env.close()
    # a collection begun without the camera does not continue with one
    with pytest.raises(PSSError, match="different settings"):
        collect_demos(DemosConfig(out=tmp_path / "plain", camera=cam, image_size=16, **cfg))
