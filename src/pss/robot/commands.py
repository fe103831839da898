"""``pss robot train | deploy | report`` and ``pss serve`` wiring: a simulated robot (or a
remote policy) put together from a preset, the shared learner, and the state machine.

A real robot plugs in through the Python API instead: implement
:class:`~pss.robot.interface.Robot` (and use :class:`ConsoleOperator` or your own
:class:`~pss.robot.interface.Operator`), then build a :class:`TrainingSession` as
:func:`build_training_session` does.
"""

from __future__ import annotations

import dataclasses
import json
import select
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import torch
import tyro

from pss.errors import PSSError
from pss.robot.clock import RealClock, VirtualClock
from pss.robot.interface import Outcome
from pss.robot.policy import TimedPolicy
from pss.robot.sim_robot import LatencyModel, PolicyFaults, SimOperator, SimRobot, SimRobotConfig
from pss.robot.state_machine import SessionConfig, TrainingSession
from pss.tasks import task_spec
from pss.utils.common import read_json, resolve_device, write_json


@dataclass
class SimArgs:
    """The simulated robot, its operator and the model's latency (shared by train and deploy)."""

    sim: str = "fetch-pick-place"
    """Task the simulated robot runs (fetch-pick-place, robomimic-lift, ...)."""
    virtual_clock: bool = False
    """Run on a virtual clock (a long session in seconds); otherwise in real time."""
    waypoint_s: float = 0.2
    settle_s: float = 0.5
    latency_s: float = 0.3
    """Model latency per query (simulated; with --server the real one adds to it)."""
    latency_jitter_s: float = 0.05
    spike_p: float = 0.0
    """Probability of an inference spike of --spike-s."""
    spike_s: float = 2.0
    reset_s: float = 15.0
    """Time the simulated operator takes to reset the scene."""
    reset_jitter_s: float = 3.0
    obs_dropout: float = 0.0
    obs_delay_s: float = 0.0
    max_waypoints: int | None = None
    """Episode limit in waypoints (default: the task's horizon)."""
    server: str | None = None
    """ws://host:port of `pss serve`: decode remotely instead of with the local base."""
    inference_timeout_s: float = 2.0
    operator: Literal["sim", "console"] = "sim"
    """sim: labels from the task's success signal; console: a person at the keyboard."""


@dataclass
class RobotTrainArgs(SimArgs):
    """A whole PSS training session on a simulated robot: RESET || UPDATE, READY, INFER ⇄ EXECUTE, LABEL."""

    episodes: int = 100
    preset: str | None = None
    """Learning settings (default: the task's CPU preset, e.g. diffusion-fetch-pick-place-pss)."""
    checkpoint: Path | None = None
    family: str = "diffusion"
    updates_per_block: float | None = None
    """Gradient steps owed per completed block (default: the preset's per-transition rate)."""
    warmup_blocks: int | None = None
    """Blocks with prior noise before the actor acts (default: the preset's warm-up steps)."""
    max_updates_per_reset: int | None = None
    max_update_s: float = 30.0
    barrier_timeout_s: float = 60.0
    hidden: tuple[int, ...] | None = None
    """SAC widths (default: the preset's)."""
    abort: tuple[int, ...] = ()
    """Attempts the simulated operator aborts half-way (a drill)."""
    die_at_query: int | None = None
    """The simulated policy dies at this query (a drill)."""
    seed: int = 0
    run_dir: Path | None = None
    """Session folder (default runs/robot/<task>-s<seed>)."""
    device: str = "cpu"
    threads: int = 1
    progress: bool = True


@dataclass
class RobotDeployArgs(SimArgs):
    """Asynchronous deployment of a trained actor (or the frozen base) on the simulated robot."""

    run_dir: tyro.conf.Positional[Path | None] = None
    """A `pss robot train` session folder (its actor is deployed); omit with --base."""
    base: bool = False
    """Deploy the frozen base with prior noise instead of a trained actor."""
    checkpoint: Path | None = None
    family: str = "diffusion"
    episodes: int = 50
    max_in_flight: int = 1
    temperature: float = 5.0
    deterministic: bool = False
    seed: int = 1
    out: Path | None = None
    """Output folder (default RUN_DIR/deploy, or runs/robot/deploy-base)."""


# ---------------------------------------------------------------------------------- operator
class ConsoleOperator:
    """A person at the terminal: s = success, f = failure, a = abort (then Enter), and Enter
    alone when the reset is done. A status line shows phase, episode, last latency and learner
    state; ``session`` (if given) is read for it."""

    KEYS = {"s": Outcome.SUCCESS, "f": Outcome.FAILURE, "a": Outcome.ABORT}

    def __init__(self, stream=None, out=None, session=None) -> None:
        self.stream, self.out, self.session = stream or sys.stdin, out or sys.stderr, session

    def status(self, msg: str) -> None:
        s = self.session
        extra = ""
        if s is not None:
            extra = (
                f" | phase {s.phase} | episode {s.episode} | last latency {s.last_latency:.2f} s"
                f" | learner: {s.learner.sac.updates} updates, {s.learner.owed} owed"
            )
        print(f"[pss] {msg}{extra}", file=self.out, flush=True)

    def _line(self, timeout: float | None) -> str | None:
        if timeout is not None and hasattr(self.stream, "fileno"):
            try:
                ready, _, _ = select.select([self.stream], [], [], timeout)
            except (ValueError, OSError):
                ready = [self.stream]
            if not ready:
                return None
        line = self.stream.readline()
        if line == "":
            raise PSSError("operator console closed (end of input)")
        return line.strip().lower()

    def label(self, robot, episode: int, waypoints: int) -> Outcome | None:
        self.status(f"episode {episode}: {waypoints} waypoints; s/f/a + Enter to end it, or wait")
        key = self._line(0.0)
        return self.KEYS.get(key[:1]) if key else None

    def reset(self, robot, episode: int) -> None:
        self.status(f"reset the scene for episode {episode}, then press Enter")
        self._line(None)
        if hasattr(robot, "reset_scene"):
            robot.reset_scene(seed=episode)


# ---------------------------------------------------------------------------------- builders
def _default_preset(task: str) -> str:
    name = task_spec(task).name
    return (
        "diffusion-fetch-pick-place-pss"
        if name == "fetch-pick-place"
        else f"diffusion-{name.split('-', 1)[1]}-pss-cpu"
    )


def _parts(args: SimArgs, clock, gen, seed: int):
    robot = SimRobot(
        args.sim,
        gen.normalization,
        clock,
        SimRobotConfig(args.waypoint_s, args.settle_s, args.obs_dropout, args.obs_delay_s, seed),
        args.max_waypoints,
    )
    return robot


def _generator(args, device):
    from pss.experiments.bases import load_frozen_base

    gen, ck, task = load_frozen_base(args.sim, args.checkpoint, args.family, None, device)
    if args.server:
        from pss.robot.server import RemoteGenerator, normalization_hash

        remote = RemoteGenerator(
            args.server,
            expect={
                "obs_dim": gen.obs_dim,
                "noise_dim": gen.noise_dim,
                "horizon": gen.horizon,
                "action_dim": gen.action_dim,
                "normalization_hash": normalization_hash(gen.normalization),
            },
            timeout_s=args.inference_timeout_s,
        )
        remote.normalization = gen.normalization
        return remote, ck
    return gen, ck


def build_training_session(args: RobotTrainArgs) -> TrainingSession:
    from pss.experiments.presets import preset
    from pss.experiments.runner import prepare_basis
    from pss.rl.learner import Learner

    device = resolve_device(args.device)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    if args.episodes < 1:
        raise PSSError(f"field 'episodes' must be >= 1, got {args.episodes}")
    cfg = preset(args.preset or _default_preset(args.sim))
    if task_spec(cfg.task).name != task_spec(args.sim).name:
        raise PSSError(f"preset '{cfg.name}' is for task '{cfg.task}', not '{args.sim}'")
    cfg = dataclasses.replace(cfg, seed=args.seed, family=args.family, checkpoint=args.checkpoint)  # type: ignore[arg-type]
    if args.hidden:
        cfg = dataclasses.replace(cfg, sac=dataclasses.replace(cfg.sac, hidden=tuple(args.hidden)))
    out = Path(args.run_dir or Path("runs") / "robot" / f"{task_spec(args.sim).name}-s{args.seed}")
    out.mkdir(parents=True, exist_ok=True)
    record = {
        "robot": json.loads(json.dumps(dataclasses.asdict(args), default=str)),
        "preset": cfg.name,
    }
    if (out / "robot.json").exists():
        old = read_json(out / "robot.json")
        keep = {"episodes", "virtual_clock", "operator", "run_dir", "device", "threads"}
        diff = sorted(
            k
            for k in set(old["robot"]) | set(record["robot"])
            if k not in keep and old["robot"].get(k) != record["robot"].get(k)
        )
        if diff:
            raise PSSError(
                f"session folder '{out}' holds a session with different {diff}; use a new --run-dir"
            )
    write_json(out / "robot.json", record)
    gen, ck = _generator(args, device)
    basis = prepare_basis(cfg, gen, out)
    per_block = (
        args.updates_per_block
        if args.updates_per_block is not None
        else cfg.gradient_steps_per_vector_step / cfg.n_envs
    )
    learner = Learner(
        out,
        task_spec(args.sim).obs_dim,
        gen,
        basis,
        cfg.bound,
        cfg.sac,
        updates_per_step=per_block,
        warmup_steps=args.warmup_blocks if args.warmup_blocks is not None else cfg.warmup_steps,
        replay_capacity=cfg.replay_capacity,
        device=device,
        seed=args.seed,
    )
    clock = VirtualClock() if args.virtual_clock else RealClock()
    robot = _parts(args, clock, gen, args.seed)
    if args.operator == "console":
        operator = ConsoleOperator()
    else:
        operator = SimOperator(
            clock, args.reset_s, args.reset_jitter_s, {a: 8 for a in args.abort}, seed=args.seed
        )
    policy = TimedPolicy(
        gen,
        clock,
        LatencyModel(args.latency_s, args.latency_jitter_s, args.spike_p, args.spike_s),
        PolicyFaults(die_at=args.die_at_query),
        args.inference_timeout_s,
        seed=args.seed,
    )
    scfg = SessionConfig(
        episodes=args.episodes,
        max_updates_per_reset=args.max_updates_per_reset,
        max_update_s=args.max_update_s,
        barrier_timeout_s=args.barrier_timeout_s,
        reward_offset=cfg.reward_offset,
        seed=args.seed,
    )
    session = TrainingSession(robot, operator, clock, learner, policy, scfg, out)
    if isinstance(operator, ConsoleOperator):
        operator.session = session
    return session


def run_robot_train(args: RobotTrainArgs) -> None:
    session = build_training_session(args)
    try:
        res = session.run()
    finally:
        session.learner.close()
    n, s = res["episodes"], res["successes"]
    from pss.experiments.metrics import wilson_interval

    lo, hi = wilson_interval(s, n)
    print(
        f"session {session.run_dir}: {n} episodes, {s} successes ({s / max(n, 1):.2f} [{lo:.2f}, {hi:.2f}]); timing: pss robot report {session.run_dir}"
    )


def run_robot_deploy(args: RobotDeployArgs) -> dict:
    from pss.robot.deploy import DeployConfig, prior_noise, run_deployment, steering_noise

    device = resolve_device("cpu")
    if args.run_dir is None and not args.base:
        raise PSSError(
            "give a session folder RUN_DIR to deploy its actor, or --base for the frozen base"
        )
    clock = VirtualClock() if args.virtual_clock else RealClock()
    if args.base:
        gen, _ = _generator(args, device)
        noise = prior_noise(gen.noise_dim, args.seed)
        out = Path(args.out or Path("runs") / "robot" / f"deploy-base-{task_spec(args.sim).name}")
    else:
        from pss.rl.learner import Learner, load_run_checkpoint
        from pss.rl.sac import SACConfig
        from pss.steering.basis import SteeringBasis
        from pss.steering.latent_env import LatentMap

        run = Path(args.run_dir)  # type: ignore[arg-type]
        if not (run / "robot.json").exists():
            raise PSSError(f"'{run}' is not a robot session folder (no robot.json)")
        rec = read_json(run / "robot.json")["robot"]
        args = dataclasses.replace(
            args,
            checkpoint=args.checkpoint
            or (Path(rec["checkpoint"]) if rec.get("checkpoint") else None),
            family=rec.get("family", args.family),
        )
        gen, _ = _generator(args, device)
        st = load_run_checkpoint(run / "checkpoints" / "latest.pt")
        sac_cfg = SACConfig(
            **{**st["sac"]["config"], "hidden": tuple(st["sac"]["config"]["hidden"])}
        )
        basis = (
            SteeringBasis.load(
                run / "basis.npz", gen.metadata.get("checkpoint_hash"), gen.noise_dim
            )
            if (run / "basis.npz").exists()
            else None
        )
        obs_dim, act_dim, bound = st["sac"]["dims"]
        learner = Learner(
            run / "deploy" / "_scratch",
            obs_dim,
            gen,
            basis,
            bound,
            sac_cfg,
            updates_per_step=0,
            warmup_steps=0,
            replay_capacity=1,
            device=device,
            seed=args.seed,
            tensorboard=False,
        )
        learner.sac.actor.load_state_dict(st["sac"]["actor"])
        noise = steering_noise(
            learner.actor_snapshot(),
            LatentMap(gen, basis, args.seed + 7),
            args.seed,
            args.deterministic,
        )
        out = Path(args.out or run / "deploy")
    robot = _parts(args, clock, gen, args.seed + 99)
    operator = (
        SimOperator(clock, args.reset_s, args.reset_jitter_s, seed=args.seed + 1000)
        if args.operator == "sim"
        else ConsoleOperator()
    )
    policy = TimedPolicy(
        gen,
        clock,
        LatencyModel(args.latency_s, args.latency_jitter_s, args.spike_p, args.spike_s),
        timeout_s=args.inference_timeout_s,
        seed=args.seed,
    )
    out.mkdir(parents=True, exist_ok=True)
    stats = run_deployment(
        robot,
        operator,
        clock,
        policy,
        noise,
        DeployConfig(args.episodes, args.max_in_flight, args.temperature),
        out / "deploy.jsonl",
    )
    summary = {
        **stats.summary(),
        "latency_s": args.latency_s,
        "waypoint_s": args.waypoint_s,
        "max_in_flight": args.max_in_flight,
        "policy": "frozen base" if args.base else f"actor of {args.run_dir}",
        "clock": "virtual" if args.virtual_clock else "real",
    }
    write_json(out / "deploy.json", summary)
    print(
        f"{summary['policy']}: success {summary['successes']}/{summary['episodes']} = {summary['success_rate']:.2f} "
        f"[{summary['ci_low']:.2f}, {summary['ci_high']:.2f}]; {summary['idle_gaps']} idle gaps (largest "
        f"{summary['largest_gap_steps']} steps), mean ESS {summary['mean_ess']:.2f} -> {out}/deploy.json"
    )
    return summary
