"""The options of ``pss robot train | deploy | report`` (tyro dataclasses; no torch, so
``pss robot --help`` stays fast).

Fields marked operational (``pss.utils.fields``) may change when a session folder is resumed:
timeouts, drills, the simulated latency and resets, the operator, progress, device. Every other
field changes what is learned and is refused.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import tyro

from pss.robot.clock import DEFAULT_UPDATE_COST_S
from pss.utils.fields import operational, ranged


@dataclass
class SimArgs:
    """The simulated robot, its operator and the model's latency (shared by train and deploy)."""

    sim: str = "fetch-pick-place"
    """Task the simulated robot runs (fetch-pick-place, robomimic-lift, ...); with --robot, the
    task whose base and preset are used."""
    robot: str | None = None
    """module:Class of a robot adapter implementing pss.robot.interface.Robot (docs/robot.md,
    "Writing a robot adapter"); replaces the simulated robot."""
    robot_config: Path | None = None
    """JSON file handed to the --robot adapter (its connection, units, safety limits)."""
    virtual_clock: bool = operational(False)
    """Run on a virtual clock (a long session in seconds); otherwise in real time."""
    waypoint_s: ranged(float, gt=0) = operational(0.2)
    """Duration of one waypoint on the robot (seconds)."""
    settle_s: ranged(float, ge=0) = operational(0.5)
    """Settle after a training block before the next state is recorded (seconds)."""
    latency_s: ranged(float, ge=0) = operational(0.3)
    """Model latency per query (simulated; with --server the real one adds to it)."""
    latency_jitter_s: ranged(float, ge=0) = operational(0.05)
    spike_p: ranged(float, ge=0, le=1) = operational(0.0)
    """Probability of an inference spike of --spike-s."""
    spike_s: ranged(float, ge=0) = operational(2.0)
    reset_s: ranged(float, ge=0) = operational(15.0)
    """Time the simulated operator takes to reset the scene."""
    reset_jitter_s: ranged(float, ge=0) = operational(3.0)
    obs_dropout: ranged(float, ge=0, lt=1) = operational(0.0)
    """Probability that an observation is dropped (a drill: the previous one comes back)."""
    obs_delay_s: ranged(float, ge=0) = operational(0.0)
    """How far observation time stamps lag (a drill)."""
    max_waypoints: ranged(int | None, ge=1) = None
    """Episode limit in waypoints (default: the task's horizon)."""
    server: str | None = operational(None)
    """ws://host:port of `pss serve` or an openpi server: decode remotely instead of with the
    local base."""
    obs_map: str | None = None
    """With --server: an observation map (a .json/.toml file, or a shipped map: openpi-libero,
    openpi-aloha, fetch-pi0-libero) for a server with its own request layout, such as an
    openpi pi0 server: its keys, image sizes and layouts, prompt, noise shape and the action
    columns the robot uses (docs/remote-policies.md)."""
    inference_timeout_s: ranged(float, gt=0) = operational(2.0)
    operator: Literal["sim", "console"] = operational("sim")
    """sim: labels from the task's success signal; console: a person at the keyboard."""
    die_at_query: ranged(int | None, ge=0) = operational(None)
    """The simulated policy dies at this query (a drill)."""


@dataclass
class RobotTrainArgs(SimArgs):
    """A whole PSS training session on a simulated robot: RESET || UPDATE, READY, INFER ⇄ EXECUTE, LABEL."""

    episodes: ranged(int, ge=1) = 100
    """Labelled episodes in the session (counted over resumes; may grow on resume)."""
    preset: str | None = None
    """Learning settings (default: the task's CPU preset, e.g. diffusion-fetch-pick-place-pss)."""
    checkpoint: Path | None = None
    """Frozen base (default: the task's shipped long-chunk base, H = 8, where one ships, e.g.
    Fetch pick-and-place; else the task's standard base)."""
    family: str | None = None
    """Generator family of the base (default: the robot default's, pss.generators.zoo
    ROBOT_FAMILY: flow for Fetch pick-and-place, whose H = 8 flow base ships; diffusion
    elsewhere, and with --server, where the server's family is checked against it)."""
    waypoints_per_block: ranged(int, ge=1) = 5
    """Waypoints each synchronous training query executes (the paper: five of 200 ms); one
    block is one transition. At most the base's chunk length."""
    gradient_steps_per_block: ranged(float | None, ge=0) = None
    """SAC gradient steps owed per completed block (one block is one transition; default: the
    preset's rate per transition, i.e. its updates per vector step / n_envs)."""
    warmup_blocks: ranged(int | None, ge=0) = None
    """Blocks acting with prior noise before the actor acts (default: ROBOT_WARMUP_EPISODES = 5
    episodes' worth, i.e. 5 x ceil(episode limit / --waypoints-per-block): 50 blocks on Fetch,
    so a 141-episode session spends most of its episodes learning; a simulation run's warm-up
    is the preset's vector steps instead, docs/robot.md)."""
    max_updates_per_reset: ranged(int | None, ge=0) = None
    max_update_s: ranged(float, gt=0) = operational(30.0)
    """Longest one UPDATE may run (on a virtual clock: its charged time); the debt left is paid
    at later resets."""
    overlap: bool = True
    """Learn while the operator resets the scene (the paper). --no-overlap: the
    overlap-disabled timing control, where the update starts once the reset has finished and
    everything else is equal (`pss robot report S --control C` compares the two)."""
    update_cost_s: ranged(float, ge=0) = DEFAULT_UPDATE_COST_S
    """With --virtual-clock: seconds charged per SAC gradient step (the cost model; default the
    rate measured here for 256x3 networks at batch 256). The measured durations go to
    updates.jsonl, so the session is a pure function of its seed."""
    barrier_timeout_s: ranged(float, gt=0) = operational(60.0)
    """Longest READY waits for the learner after the reset; beyond it the robot holds."""
    hidden: tuple[ranged(int, ge=1), ...] | None = None
    """SAC widths (default: the preset's)."""
    probe_method: Literal["fd", "jacobian", "sketch"] | None = None
    """How the session's probe measures the response (default: the preset's, fd). sketch needs
    2 + probe_directions + 2k decodes per state instead of D + 1: the choice for a served VLA
    (pi0: D = 1600)."""
    probe_directions: ranged(int, ge=1) = 64
    """With --probe-method sketch: Gaussian directions per state."""
    abort: tuple[ranged(int, ge=0), ...] = operational(())
    """Attempts the simulated operator aborts half-way (a drill)."""
    seed: int = 0
    run_dir: Path | None = operational(None)
    """Session folder (default runs/robot/<task>-s<seed>)."""
    device: str = operational("cpu")
    threads: ranged(int, ge=0) = operational(1)
    progress: bool = operational(True)


@dataclass
class RobotDeployArgs(SimArgs):
    """Asynchronous deployment of a trained actor (or the frozen base) on the simulated robot."""

    run_dir: tyro.conf.Positional[Path | None] = None
    """A `pss robot train` session folder (its actor is deployed); omit with --base."""
    base: bool = False
    """Deploy the frozen base with prior noise instead of a trained actor."""
    checkpoint: Path | None = None
    """Frozen base with --base (default: the task's shipped long-chunk base where one ships)."""
    family: str | None = None
    """Generator family of the base with --base (default as for `pss robot train`)."""
    episodes: ranged(int, ge=1) = 50
    aggregate: bool = True
    """Temporal aggregation of overlapping predictions (--no-aggregate: the newest chunk only)."""
    max_in_flight: ranged(int, ge=1) = 1
    temperature: ranged(float, ge=0) = 5.0
    deterministic: bool = False
    seed: int = 1
    out: Path | None = None
    """Output folder (default RUN_DIR/deploy, or runs/robot/deploy-base)."""
    progress: bool = operational(True)
    """A progress bar over the episodes (--no-progress, as on every long-running command)."""


ROBOT_COMMANDS = ("train", "deploy", "report")


def robot_union() -> Any:
    """``pss robot``'s CLI type: train, deploy and report as tyro subcommands."""
    from typing import Annotated, Union

    from pss.robot.timing import RobotReportArgs

    return Union[  # noqa: UP007
        Annotated[RobotTrainArgs, tyro.conf.subcommand("train")],
        Annotated[RobotDeployArgs, tyro.conf.subcommand("deploy")],
        Annotated[RobotReportArgs, tyro.conf.subcommand("report")],
    ]
