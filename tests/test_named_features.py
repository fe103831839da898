"""A task with two vector features (``fetch-pick-place-goal``: the Fetch state and the goal)
through the environment, ``pss probe``, ``pss train``, ``pss serve`` + ``pss train --server``
and a robot session.

The task is ``fetch-pick-place`` with its one vector named in two parts, so the built-in Fetch
base reads it as the same state: every figure must equal the flat task's, bit for bit. That is
what makes the dict path checkable (a wrong order, a lost feature or a feature read twice would
change the numbers), and it is why the comparisons below are exact."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from pss.cli import main
from pss.observation import ObservationSpec
from tests.tiny_runs import TINY_TRAIN, evals_without_wall

pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")

GOAL, FLAT = "fetch-pick-place-goal", "fetch-pick-place"
SPEC = ObservationSpec.vectors(state=25, goal=3)


def test_the_env_names_the_parts_of_the_simulators_one_vector():
    from pss.envs import make_env
    from pss.generators import load_generator
    from pss.generators.zoo import builtin_checkpoint

    norm = load_generator(builtin_checkpoint(FLAT, "diffusion")).normalization
    goal, flat = make_env(GOAL, normalization=norm), make_env(FLAT, normalization=norm)
    try:
        assert goal.observation_spec == SPEC and set(goal.observation_space.spaces) == set(SPEC)
        o, _ = goal.reset(seed=3)
        f, _ = flat.reset(seed=3)
        assert set(o) == {"state", "goal"} and o["state"].shape == (25,) and o["goal"].shape == (3,)
        np.testing.assert_array_equal(np.concatenate([o["state"], o["goal"]]), f)
        # the goal part is the normalized desired goal, not some other 3 numbers
        raw_goal = goal.unwrapped.raw_state()["goal"]
        lo = norm.normalize_obs(np.concatenate([np.zeros(25), raw_goal]))[25:]
        np.testing.assert_allclose(o["goal"], lo, rtol=0, atol=1e-6)
        assert goal.observation_space.contains(o)
    finally:
        goal.close()
        flat.close()


def test_probe_of_the_named_task_is_the_flat_tasks(tmp_path):
    for task in (GOAL, FLAT):
        out = tmp_path / task
        assert main(["probe", "--task", task, "--out", str(out), "--n", "16", "--no-progress"]) == 0
    a, b = (json.loads((tmp_path / t / "spectrum.json").read_text()) for t in (GOAL, FLAT))
    assert a["eigenvalues"] == b["eigenvalues"] and a["checkpoint_hash"] == b["checkpoint_hash"]
    assert (tmp_path / GOAL / "basis.npz").read_bytes() == (
        tmp_path / FLAT / "basis.npz"
    ).read_bytes()


@pytest.fixture(scope="module")
def flat_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("flat") / "run"
    assert (
        main(
            [
                "train",
                "diffusion-fetch-pick-place-pss",
                "--task",
                FLAT,
                "--run-dir",
                str(run),
                *TINY_TRAIN,
            ]
        )
        == 0
    )
    return run


def test_training_on_named_features_matches_the_flat_task_and_stores_them(flat_run, tmp_path):
    run = tmp_path / "goal"
    assert (
        main(
            [
                "train",
                "diffusion-fetch-pick-place-pss",
                "--task",
                GOAL,
                "--run-dir",
                str(run),
                *TINY_TRAIN,
            ]
        )
        == 0
    )
    assert evals_without_wall(run) == evals_without_wall(flat_run)
    # the replay holds each feature under its name, at its width, in the flat run's numbers
    replay = np.load(sorted((run / "checkpoints").glob("replay-*.npz"))[-1])
    flat = np.load(sorted((flat_run / "checkpoints").glob("replay-*.npz"))[-1])
    assert replay["obs.state"].shape[1:] == (25,) and replay["obs.goal"].shape[1:] == (3,)
    np.testing.assert_array_equal(
        np.concatenate([replay["next_obs.state"], replay["next_obs.goal"]], 1), flat["next_obs"]
    )
    ck = torch.load(run / "checkpoints" / "latest.pt", weights_only=True)
    assert ObservationSpec.from_json(ck["sac"]["observation_spec"]) == SPEC


def test_a_served_base_of_the_named_task_announces_its_features_and_trains_alike(
    flat_run, tmp_path
):
    from pss.remote.generator import connect_base
    from tests.serving import served_base

    websockets = pytest.importorskip("websockets", reason="needs the robot extra (websockets)")
    del websockets
    with served_base(GOAL) as (url, _):
        gen, task = connect_base(url, None)
        try:
            assert task == GOAL and gen.observation_spec == SPEC
            assert gen.meta["observation_spec"] == SPEC.to_json()
        finally:
            gen.close()
        run = tmp_path / "served"
        assert main(["train", "diffusion-fetch-pick-place-pss", "--task", GOAL, "--server", url,
                     "--run-dir", str(run), *TINY_TRAIN]) == 0  # fmt: skip
    assert evals_without_wall(run) == evals_without_wall(flat_run)


def test_a_robot_session_on_named_features_matches_the_flat_robots(tmp_path):
    def session(task: str) -> list[dict]:
        out = tmp_path / task
        cli = ["robot", "train", "--sim", task, "--virtual-clock", "--episodes", "3", "--hidden",
               "16", "16", "--warmup-blocks", "2", "--reset-s", "1", "--run-dir", str(out),
               "--no-progress", "--waypoints-per-block", "4"]  # fmt: skip
        assert main(cli) == 0
        keep = ("outcome", "truncated", "blocks", "stored", "waypoints")
        lines = [json.loads(x) for x in (out / "session.jsonl").read_text().splitlines()]
        return [{k: e.get(k) for k in keep} for e in lines if e.get("phase") == "LABEL"]

    goal, flat = session(GOAL), session(FLAT)
    assert len(goal) == 3 and goal == flat
    replay = np.load(sorted((tmp_path / GOAL / "checkpoints").glob("replay-*.npz"))[-1])
    assert replay["obs.state"].shape[1:] == (25,) and replay["obs.goal"].shape[1:] == (3,)
    # the session learned the same actor from the same transitions
    a, b = (
        torch.load(tmp_path / t / "checkpoints" / "latest.pt", weights_only=True)["sac"]["actor"]
        for t in (GOAL, FLAT)
    )
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    # and its actor deploys asynchronously (aggregated chunks) as the flat session's does
    deployed = {}
    for t in (GOAL, FLAT):
        out = tmp_path / f"deploy-{t}"
        assert main(["robot", "deploy", str(tmp_path / t), "--sim", t, "--virtual-clock",
                     "--episodes", "2", "--aggregate", "--max-in-flight", "2", "--out", str(out),
                     "--no-progress"]) == 0  # fmt: skip
        d = json.loads((out / "deploy.json").read_text())
        deployed[t] = {k: d[k] for k in ("successes", "commands", "mean_ess", "stale_chunks")}
    assert deployed[GOAL] == deployed[FLAT] and deployed[GOAL]["commands"] > 0


def test_a_plugged_in_robot_with_named_features_trains_on_them(tmp_path):
    """A robot adapter whose RobotSpec names its features (here the plug-in test adapter over
    the goal task): the base is bound to the robot's features and the session's replay keeps
    them, with no --sim task that has them."""
    (tmp_path / "robot.json").write_text(json.dumps({"task": GOAL, "max_waypoints": 12}))
    out = tmp_path / "s"
    cli = ["robot", "train", "--robot", "tests.plugins:SomeRobot", "--robot-config",
           str(tmp_path / "robot.json"), "--virtual-clock", "--episodes", "2", "--hidden", "16",
           "16", "--warmup-blocks", "2", "--reset-s", "1", "--run-dir", str(out), "--no-progress",
           "--waypoints-per-block", "4"]  # fmt: skip
    assert main(cli) == 0
    replay = np.load(sorted((out / "checkpoints").glob("replay-*.npz"))[-1])
    assert replay["obs.state"].shape[1:] == (25,) and replay["obs.goal"].shape[1:] == (3,)
    ck = torch.load(out / "checkpoints" / "latest.pt", weights_only=True)
    assert ObservationSpec.from_json(ck["sac"]["observation_spec"]) == SPEC
