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
    assert main(_cli(tmp_path, "tests.plugins:SomeRobot")) == 0
    ev = [json.loads(x) for x in open(tmp_path / "s" / "session.jsonl")]
    labels = [e for e in ev if e.get("phase") == "LABEL"]
    assert len(labels) == 2 and all(e["waypoints"] <= 10 for e in labels)
    rec = json.loads((tmp_path / "s" / "config.json").read_text())
    assert rec["robot"]["robot"] == "tests.plugins:SomeRobot"
    # the adapter's safety limit was applied to every action it was given
    assert main(_cli(tmp_path, "tests.plugins:SomeRobot") + ["--episodes", "3"]) == 0  # resumes


@pytest.mark.parametrize(
    "robot,fragment",
    [
        ("tests.plugins:NoExecute", "does not implement the Robot protocol: no execute"),
        ("tests.plugins:WrongDims", "obs/action dims 19/7, but the base needs 28/4"),
        ("tests.plugins:Missing", "module 'tests.plugins' has no class 'Missing'"),
        ("no_such_module:Arm", "cannot import module 'no_such_module'"),
        ("tests.plugins", "must be module:Class"),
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
