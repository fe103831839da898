"""Plug-in robots from the command line: `pss robot train --robot module:Class --robot-config
FILE.json` runs a session on a user's adapter, and an adapter that breaks the Robot protocol or
disagrees with the base is refused in one line, before anything is written."""

import json

import pytest

from pss.cli import main

pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra (gymnasium-robotics)")


def _cli(tmp_path, robot, **cfg):
    (tmp_path / "robot.json").write_text(json.dumps({"max_step": 0.5, "max_waypoints": 10, **cfg}))
    return [
        "robot", "train", "--robot", robot, "--robot-config", str(tmp_path / "robot.json"),
        "--virtual-clock", "--episodes", "2", "--hidden", "16", "16", "--warmup-blocks", "2",
        "--reset-s", "1", "--run-dir", str(tmp_path / "s"), "--no-progress",
        "--waypoints-per-block", "4",
    ]  # fmt: skip


def test_a_session_runs_on_a_plugged_in_robot(tmp_path):
    import numpy as np

    from pss.robot.args import RobotTrainArgs
    from pss.robot.commands import build_training_session
    from tests.plugins import SomeRobot

    assert main(_cli(tmp_path, "tests.plugins:SomeRobot")) == 0  # the command line
    ev = [json.loads(x) for x in open(tmp_path / "s" / "session.jsonl")]
    labels = [e for e in ev if e.get("phase") == "LABEL"]
    assert len(labels) == 2 and all(e["waypoints"] <= 10 for e in labels)  # its config's limit
    # in process, the same folder resumed for a third episode: the adapter runs the session
    (tmp_path / "robot.json").write_text(json.dumps({"max_step": 0.5, "max_waypoints": 10}))
    s = build_training_session(
        RobotTrainArgs(
            robot="tests.plugins:SomeRobot", robot_config=tmp_path / "robot.json", virtual_clock=True,
            episodes=3, hidden=(16, 16), warmup_blocks=2, reset_s=1, run_dir=tmp_path / "s",
            progress=False, waypoints_per_block=4,
        )
    )  # fmt: skip
    from pss.learning.learner import load_run_checkpoint

    assert isinstance(s.robot, SomeRobot)
    before = load_run_checkpoint(tmp_path / "s" / "checkpoints" / "latest.pt")["counters"][
        "env_steps"
    ]
    s.run()
    sent = np.array(s.robot.sent)
    assert len(sent) == s.learner.counters.env_steps - before  # every waypoint went through it
    assert np.abs(sent).max() <= 0.5  # its safety limit, applied to what it was given
    ev = [json.loads(x) for x in open(tmp_path / "s" / "session.jsonl")]
    assert (
        sum(e.get("phase") == "LABEL" for e in ev) == 3
        and sum(e.get("phase") == "RESUME" for e in ev) == 1
    )


@pytest.mark.parametrize(
    "robot,fragment",
    [
        ("tests.plugins:NoExecute", "does not implement the Robot protocol: no execute"),
        ("tests.plugins:WrongDims", "obs/action dims 19/7, but the base needs 28/4"),
        ("tests.plugins:Missing", "module 'tests.plugins' has no class 'Missing'"),
        ("no_such_module:Arm", "cannot import module 'no_such_module'"),
        ("tests.plugins", "must be module:Class"),
        ("tests.plugins:NotASpec", "has no spec of type pss.robot.interface.RobotSpec"),
        ("tests.plugins:Raises", "failed to start (ConnectionError: no arm on /dev/ttyUSB0)"),
    ],
)
def test_an_adapter_that_breaks_the_protocol_is_one_line(robot, fragment, tmp_path, capsys):
    assert main(_cli(tmp_path, robot)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and fragment in err, err
    assert not (tmp_path / "s" / "config.json").exists()  # nothing written


def test_a_broken_robot_config_is_one_line(tmp_path, capsys):
    cli = _cli(tmp_path, "tests.plugins:SomeRobot")
    (tmp_path / "robot.json").write_text("{not json")
    assert main(cli) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "robot_config" in err and "not valid JSON" in err


def test_a_missing_robot_config_is_one_line(tmp_path, capsys):
    cli = _cli(tmp_path, "tests.plugins:SomeRobot")
    (tmp_path / "robot.json").unlink()
    assert main(cli) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "robot_config" in err and "does not exist" in err
    (tmp_path / "robot.json").write_text("[1, 2]")
    assert main(cli) == 2
    assert "must hold a JSON object" in capsys.readouterr().err


def test_deploy_runs_on_a_plugged_in_robot(tmp_path):
    (tmp_path / "robot.json").write_text(json.dumps({"max_step": 0.5, "max_waypoints": 10}))
    out = tmp_path / "d"
    cli = ["robot", "deploy", "--base", "--robot", "tests.plugins:SomeRobot", "--robot-config",
           str(tmp_path / "robot.json"), "--virtual-clock", "--episodes", "2", "--out", str(out)]  # fmt: skip
    assert main(cli) == 0
    d = json.loads((out / "deploy.json").read_text())
    assert d["episodes"] == 2 and d["commands"] > 0


def test_an_observation_that_breaks_the_robots_spec_holds_it_in_one_line(tmp_path, capsys):
    """Caught where the observation arrives, not deep in a network: the robot holds, the line
    names the feature and the shape expected, and the session's folder keeps what it wrote."""
    rc = main(_cli(tmp_path, "tests.plugins:ShortState"))
    err = capsys.readouterr().err
    assert rc != 0 and err.count("\n") == 1, err
    assert "robot 'plugin:some' observation feature 'state' must have shape [28], got [27]" in err
    ev = [json.loads(x) for x in open(tmp_path / "s" / "session.jsonl")]
    assert ev[-1]["phase"] == "HOLD" and "must have shape [28]" in ev[-1]["reason"]
    assert (tmp_path / "s" / "config.json").exists()


def test_an_adapter_with_a_camera_trains_and_deploys_an_actor_that_sees_it(tmp_path, capsys):
    import torch

    rc = main(_cli(tmp_path, "tests.plugins:CameraRobot"))
    err = capsys.readouterr().err
    if rc != 0 and "MUJOCO_GL" in err:
        pytest.skip(f"no offscreen rendering here: {err.strip()}")
    assert rc == 0, err
    ck = torch.load(tmp_path / "s" / "checkpoints" / "latest.pt", weights_only=True)
    spec = ck["sac"]["observation_spec"]
    assert list(spec) == ["state", "image.gripper_camera_rgb"]  # SAC observes what it gives
    assert spec["image.gripper_camera_rgb"]["shape"] == [16, 16, 3]
    rc = main(
        ["robot", "deploy", str(tmp_path / "s"), "--robot", "tests.plugins:CameraRobot",
         "--robot-config", str(tmp_path / "robot.json"), "--episodes", "1", "--virtual-clock",
         "--no-progress"]
    )  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    assert json.loads((tmp_path / "s" / "deploy" / "deploy.json").read_text())["episodes"] == 1
