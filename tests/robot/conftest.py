"""Shared pieces of the robot-runtime tests."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture
def tiny_fetch_session():
    """A factory for the small two-episode Fetch training session on a virtual clock that the
    server tests decode through (locally, or through a server with ``server=URL``)."""
    pytest.importorskip("gymnasium_robotics", reason="needs the fetch extra")
    from pss.generators.zoo import builtin_checkpoint
    from pss.robot.args import RobotTrainArgs
    from pss.robot.commands import build_training_session

    def make(run_dir: Path, **kw):
        if "server" not in kw:  # a served base needs no local copy: the server's is used
            kw["checkpoint"] = builtin_checkpoint("fetch-pick-place", "diffusion")  # what is served
        return build_training_session(
            RobotTrainArgs(
                sim="fetch-pick-place",
                virtual_clock=True,
                episodes=2,
                hidden=(16, 16),
                warmup_blocks=4,
                max_waypoints=12,
                run_dir=run_dir,
                waypoints_per_block=4,
                progress=False,
                **kw,
            )
        )

    return make
