"""The robot runtime behaves as the paper's system does: five-waypoint training blocks, a
deployment whose aggregation combines predictions at the defaults, the last fractional point
held, failures the operator declares stored as terminals (a time limit stays a truncation, its
last block with the actions it executed), and an inference spike past the timeout retried."""

import json

import numpy as np
import pytest

from pss.cli import main
from pss.remote.faults import PolicyFaults
from pss.robot.aggregation import TemporalAggregator
from pss.robot.commands import build_training_session
from pss.robot.interface import Outcome
from pss.robot.sim_robot import SimOperator, SimRobot
from tests.robot.test_deploy import _deploy
from tests.robot.test_session import args, phases

pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")


def test_train_help_shows_five_waypoint_blocks(capsys):
    assert main(["robot", "train", "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert (
        "--waypoints-per-block INT" in out
        and "(default: 5; accepts >= 1)" in out.split("--waypoints-per-block")[1][:400]
    )
    assert "one block is one transition" in out and "per completed block" in out


def test_a_session_executes_five_waypoint_blocks_and_stores_the_last_as_executed(tmp_path):
    # 12 waypoints: blocks of 5, 5 and, at the time limit, the 2 the episode had left
    s = build_training_session(args(tmp_path, episodes=2, max_waypoints=12, reset_s=1.0))
    assert s.policy.horizon >= 8  # the robot's default base has long chunks
    s.run()
    ev = phases(tmp_path / "s")
    labels = [e for e in ev if e["phase"] == "LABEL"]
    executed = [e["waypoints"] for e in ev if e["phase"] == "EXECUTE"]
    rb = s.learner.replay
    assert any(lab["truncated"] for lab in labels)  # at least one time limit to check
    i = 0
    for lab in labels:
        n = lab["blocks"]
        blocks = executed[i : i + n]
        assert blocks[:-1] == [5] * (n - 1) and 1 <= blocks[-1] <= 5
        if lab["truncated"]:
            assert blocks == [5, 5, 2] and rb.done[i + 2] == 0.0  # a truncation, not a terminal
            assert float(rb.reward[i + 2]) == pytest.approx(-2.0)  # the 2 actions it executed
        i += n
    assert s.learner.counters.env_steps == sum(executed)


def test_too_long_a_block_for_the_chunk_is_one_line(tmp_path, capsys):
    cli = ["robot", "train", "--sim", "fetch-pick-place", "--virtual-clock", "--episodes", "1",
           "--waypoints-per-block", "9", "--run-dir", str(tmp_path / "s"), "--no-progress"]  # fmt: skip
    assert main(cli) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'waypoints_per_block' is 9" in err and "chunks hold 8" in err
    assert not (tmp_path / "s").exists()  # refused before anything was written


def test_the_operator_declares_a_failure_when_the_object_leaves_the_workspace(
    tmp_path, monkeypatch
):
    from pss.generators import load_generator
    from pss.generators.zoo import builtin_checkpoint
    from pss.robot.clock import VirtualClock

    gen = load_generator(builtin_checkpoint("fetch-pick-place", "diffusion"))
    robot = SimRobot("fetch-pick-place", gen.normalization, VirtualClock())
    robot.reset_scene(seed=1)
    start = robot._object().copy()
    op = SimOperator(VirtualClock())
    assert robot.failed is None and op.label(robot, 0, 3) is None
    monkeypatch.setattr(robot, "_object", lambda: start + np.array([0.4, 0.0, 0.0]))
    assert "left the workspace" in robot.failed and op.label(robot, 0, 3) is Outcome.FAILURE
    monkeypatch.setattr(robot, "_object", lambda: start + np.array([0.0, 0.0, -0.3]))
    assert "fell" in robot.failed
    monkeypatch.setattr(robot, "_object", lambda: start + np.array([0.0, 0.0, 0.3]))
    assert robot.failed is None  # lifted is not fallen
    monkeypatch.setattr(robot, "_object", lambda: start + np.array([0.25, 0.25, 0.0]))
    assert "left the workspace" in robot.failed  # 0.35 m horizontally, though 0.25 per axis
    monkeypatch.setattr(robot, "_object", lambda: start + np.array([0.2, 0.0, -0.05]))
    assert robot.failed is None
    robot.env.close()


def test_a_declared_failure_is_stored_as_a_terminal_a_time_limit_is_not(tmp_path, monkeypatch):
    # the object "leaves the workspace" after 7 waypoints of the first episode only
    real = SimRobot.failed

    def failing(self):
        if self.waypoints >= 7 and not getattr(self, "_failed_once", False):
            return "the object left the workspace (test)"
        return real.fget(self)

    monkeypatch.setattr(SimRobot, "failed", property(failing))
    s = build_training_session(args(tmp_path, episodes=2, max_waypoints=20, reset_s=1.0))
    orig_reset = SimRobot.reset_scene

    def reset(self, seed):  # only the first episode fails
        if self.waypoints:
            self._failed_once = True
        orig_reset(self, seed)

    monkeypatch.setattr(SimRobot, "reset_scene", reset)
    s.run()
    labels = [e for e in phases(tmp_path / "s") if e["phase"] == "LABEL"]
    first = labels[0]
    assert (
        first["outcome"] == "failure" and not first["truncated"] and "workspace" in first["reason"]
    )
    rb = s.learner.replay
    n = first["blocks"]
    assert n == 2 and rb.done[n - 1] == 1.0 and rb.done[: n - 1].sum() == 0  # terminal
    second = labels[1]  # no declared failure: a success or the time limit
    assert second["reason"] is None and (second["truncated"] or second["outcome"] == "success")
    if second["truncated"]:  # a time limit: bootstrapped, not a terminal
        assert rb.done[n + second["blocks"] - 1] == 0.0


def test_a_spike_past_the_timeout_is_retried_and_the_deployment_goes_on(tmp_path):
    # query 5 takes 3 s against a 2 s timeout: the robot holds, asks again, and continues
    s, log = _deploy(
        tmp_path, 0.3, episodes=3, faults=PolicyFaults(stall_at=5, stall_s=3.0), timeout_s=2.0
    )
    assert s["timeouts"] == 1 and s["episodes"] == 3 and s["stopped"] is None
    assert not any(e["event"] == "hold_timeout" for e in log)  # no episode given up
    i = next(i for i, e in enumerate(log) if e["event"] == "timeout")
    assert log[i]["chunk"] == 5 and log[i]["after_s"] == pytest.approx(2.0)
    nxt = [e["event"] for e in log[i + 1 :]]
    assert nxt.index("drop_points") < nxt.index("label")  # asked again within the episode
    assert s["largest_gap_steps"] >= 3  # the robot held while it waited


def test_deploy_json_is_written_when_a_fault_stops_the_deployment(tmp_path, capsys):
    out = tmp_path / "d"
    cli = ["robot", "deploy", "--base", "--sim", "fetch-pick-place", "--virtual-clock",
           "--episodes", "3", "--die-at-query", "12", "--out", str(out),
           "--no-progress"]  # fmt: skip
    assert main(cli) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "deployment inference failed" in err
    d = json.loads((out / "deploy.json").read_text())
    assert "stopped" in d and "deployment inference failed" in d["stopped"] and d["commands"] > 0


def test_at_the_defaults_deployment_combines_predictions(tmp_path, capsys):
    """300 +- 50 ms latency, 200 ms waypoints, one query in flight, the long-chunk base: each
    new chunk's aligned remainder overlaps the previous ones, so the weights' ESS exceeds 1."""
    out = tmp_path / "d"
    cli = ["robot", "deploy", "--base", "--sim", "fetch-pick-place", "--virtual-clock",
           "--episodes", "3", "--out", str(out)]  # fmt: skip
    assert main(cli) == 0
    d = json.loads((out / "deploy.json").read_text())
    assert d["horizon"] >= 8 and d["mean_ess"] > 1.2 and d["idle_gaps"] == 0
    assert d["stopped"] is None and d["aggregate"] is True
    printed = capsys.readouterr().out
    assert "episodes without motion" in printed and "mean ESS" in printed
    # the ablation: the newest chunk only, every command from one prediction
    assert main(cli[:-2] + ["--out", str(tmp_path / "n"), "--no-aggregate"]) == 0
    n = json.loads((tmp_path / "n" / "deploy.json").read_text())
    assert n["mean_ess"] == 1.0 and n["aggregate"] is False
    assert np.isfinite(d["mean_squared_jerk"]) and np.isfinite(n["mean_squared_jerk"])


def test_without_aggregation_the_newest_chunk_commands_alone():
    agg = TemporalAggregator(2, 0.2, aggregate=False)
    agg.start_episode(1, 0.0)
    # the newest chunk (the larger id) arrives first: "newest" is by id, not by arrival
    agg.add_chunk(np.full((4, 2), 0.6), 0.0, epoch=1, chunk_id=1, current_step=0)
    agg.add_chunk(np.full((4, 2), 0.2), 0.0, epoch=1, chunk_id=0, current_step=0)
    cmd = agg.command(1)
    np.testing.assert_allclose(cmd.action, [0.6, 0.6])
    assert cmd.ess == 1.0 and cmd.n_predictions == 1


def test_mean_squared_jerk_is_the_squared_third_difference_without_the_gripper():
    from pss.robot.deploy import mean_squared_jerk

    t = np.arange(8, dtype=float)
    rng = np.random.default_rng(0)
    commands = [np.array([ti**3, 2 * ti**3, rng.uniform(-1, 1)]) for ti in t]  # gripper: noise
    keep = np.array([True, True, False])
    # the third difference of t^3 is 6 at every step: 36 and 144, averaged
    assert mean_squared_jerk(commands, keep) == pytest.approx((36 + 144) / 2)
    assert mean_squared_jerk(commands[:3], keep) is None


def test_the_robots_default_base_falls_back_to_the_standard_one(tmp_path, monkeypatch):
    import shutil

    from pss.generators import zoo

    shutil.copy(
        zoo.bases_dir() / "fetch-pick-place_diffusion.pt",
        tmp_path / "fetch-pick-place_diffusion.pt",
    )
    shutil.copy(
        zoo.bases_dir() / "fetch-pick-place_diffusion_h8.pt",
        tmp_path / "fetch-pick-place_diffusion_h8.pt",
    )
    shutil.copy(
        zoo.bases_dir() / "fetch-pick-place_diffusion.pt", tmp_path / "fetch-push_diffusion.pt"
    )
    monkeypatch.setattr(zoo, "bases_dir", lambda: tmp_path)
    assert zoo.robot_base("fetch-pick-place").name == "fetch-pick-place_diffusion_h8.pt"
    assert zoo.robot_base("fetch-push").name == "fetch-push_diffusion.pt"  # no long-chunk base
    with pytest.raises(
        Exception, match=r"shipped: \['fetch-pick-place_diffusion', 'fetch-push_diffusion'\]"
    ):
        zoo.builtin_checkpoint("robomimic-lift")  # the list leaves the long-chunk variant out


def test_deploy_takes_no_progress_like_every_long_running_command(tmp_path, capsys):
    argv = [
        "robot",
        "deploy",
        "--base",
        "--episodes",
        "1",
        "--virtual-clock",
        "--out",
        str(tmp_path / "d"),
    ]
    assert main([*argv, "--no-progress"]) == 0
    assert "deploy:" not in capsys.readouterr().err  # no bar
    for command in (
        ["robot", "train"],
        ["robot", "deploy"],
        ["train", "diffusion-fetch-pick-place-pss"],
        ["sweep", "fetch-smoke"],
        ["probe", "--out", "x"],
        ["demos", "--task", "lift", "--out", "x"],
        ["pretrain", "--data", "x", "--out", "y"],
        ["eval"],
        ["demo"],
    ):
        assert main([*command, "--help"]) == 0
        assert "--no-progress" in capsys.readouterr().out, command
