"""``pss robot train | deploy`` wiring: a simulated robot (or a served policy) put together from
a preset through the learning layer's one builder, and the state machine around it. The
commands' options are in :mod:`pss.robot.args`, the person at the terminal in
:mod:`pss.robot.console`.

A real robot plugs in through the Python API: implement :class:`~pss.robot.interface.Robot`
(and use :class:`~pss.robot.console.ConsoleOperator` or your own
:class:`~pss.robot.interface.Operator`), then build a :class:`TrainingSession` as
:func:`build_training_session` does (docs/robot.md).
"""

from __future__ import annotations

import contextlib
import dataclasses
import sys
from pathlib import Path
from typing import Any

import torch

from pss.errors import PSSError
from pss.generators.base import camera_options
from pss.learning.build import load_actor, load_base, make_learner, prepare_basis
from pss.learning.config import TrainConfig
from pss.learning.presets import preset
from pss.learning.rewards import reward_shaping
from pss.learning.run_folder import check_resume, config_record
from pss.remote.client import check_server_url
from pss.remote.faults import PolicyFaults
from pss.robot.args import RobotDeployArgs, RobotTrainArgs, SimArgs
from pss.robot.clock import RealClock, VirtualClock
from pss.robot.console import ConsoleOperator
from pss.robot.policy import TimedPolicy
from pss.robot.sim_robot import LatencyModel, SimOperator, SimRobot, SimRobotConfig
from pss.robot.state_machine import SessionConfig, TrainingSession
from pss.tasks import task_spec
from pss.utils.common import derive_seed, read_json, resolve_device, write_json
from pss.utils.folders import FolderChanges, RunLock
from pss.utils.paths import check_output_dir
from pss.utils.stats import wilson_interval

# ---------------------------------------------------------------------------------- builders
PROBE_TIMEOUT_S = 60.0
"""Seconds a served base may take per probe request (the session's own timeout is its
--inference-timeout-s, sized for one robot query)."""


def _default_preset(task: str, family: str = "diffusion") -> str:
    name = task_spec(task).bases_of  # a task that steers another's bases takes its preset
    return (
        f"{family}-fetch-pick-place-pss"
        if name == "fetch-pick-place"
        else f"{family}-{name.split('-', 1)[1]}-pss-cpu"
    )


def with_family(args: Any) -> Any:
    """``args`` with ``family`` resolved: as given; else that of ``--checkpoint``; else
    diffusion for a served base (what `pss serve` serves by default; a server of another family
    says so in one line at connect); else the robot default base's for the task
    (pss.generators.zoo.robot_family)."""
    if args.family is not None:
        return args
    if args.checkpoint is not None:
        from pss.generators.checkpoint import load_generator

        fam = load_generator(args.checkpoint).family
    elif args.server:
        fam = "diffusion"
    else:
        from pss.generators.zoo import robot_family

        fam = robot_family(task_spec(args.sim).bases_of)
    return dataclasses.replace(args, family=fam)


ROBOT_FRAME_CAPACITY = 50_000
"""Replay capacity (blocks) of a session whose learner stores camera frames: 0.6 GB of 64 px
frames, against the paper's session of 141 episodes (at most a few thousand blocks)."""


ROBOT_WARMUP_EPISODES = 5
"""Episodes' worth of blocks a session acts with prior noise by default (the paper's session
has 141 episodes; the simulation's warm-up, counted in vector steps, would fill 130 of them)."""


def robot_warmup_blocks(args: RobotTrainArgs, max_waypoints: int) -> int:
    """``--warmup-blocks``, or :data:`ROBOT_WARMUP_EPISODES` episodes of at most
    ``max_waypoints`` waypoints in blocks of ``--waypoints-per-block``."""
    if args.warmup_blocks is not None:
        return args.warmup_blocks
    return ROBOT_WARMUP_EPISODES * -(-max_waypoints // args.waypoints_per_block)


def session_config(args: RobotTrainArgs) -> TrainConfig:
    """The learning configuration of a session: its preset with the session's overrides."""
    args = with_family(args)
    cfg = preset(args.preset or _default_preset(args.sim, args.family))
    sim = task_spec(args.sim)
    if task_spec(cfg.task).name not in (sim.name, sim.bases_of):
        raise PSSError(f"preset '{cfg.name}' is for task '{cfg.task}', not '{args.sim}'")
    sac = cfg.sac if not args.hidden else dataclasses.replace(cfg.sac, hidden=tuple(args.hidden))
    cfg = dataclasses.replace(
        cfg,
        task=sim.name,
        seed=args.seed,
        family=args.family,  # type: ignore[arg-type]
        # a served base needs no local copy (its metadata says everything); one given fills in
        # what a stock openpi server does not announce
        checkpoint=args.checkpoint
        if args.server
        else args.checkpoint or _robot_base(args.sim, args.family),
        server=args.server,
        server_timeout_s=args.inference_timeout_s,
        obs_map=_map_reference(args.obs_map),
        sac=sac,
        probe_method=args.probe_method or cfg.probe_method,
        probe_directions=args.probe_directions,
        device=args.device,
        threads=args.threads,
        progress=args.progress,
        run_dir=args.run_dir,
    )
    cfg.validate()
    return cfg


def _map_reference(obs_map: str | None) -> str | None:
    """A map file by its absolute path (a deployment may run from another folder); a shipped
    map by its name."""
    if obs_map is None or not Path(obs_map).is_file():
        return obs_map
    return str(Path(obs_map).resolve())


def _robot_base(task: str, family: str) -> Path:
    from pss.generators.zoo import robot_base

    return robot_base(task_spec(task).bases_of, family)


def _robot(args: SimArgs, clock, gen, seed: int, env_options: dict | None = None):
    """The simulated robot, or the ``--robot`` adapter (checked against the base).
    ``env_options``: the simulator's camera, for a learner that observes one."""
    if args.robot:
        from pss.robot.plugin import load_robot

        return load_robot(args.robot, args.robot_config, clock, gen)
    return SimRobot(
        args.sim,
        gen.normalization,
        clock,
        SimRobotConfig(args.waypoint_s, args.settle_s, args.obs_dropout, args.obs_delay_s, seed),
        args.max_waypoints,
        env_options=env_options,
    )


def _robot_record(args: RobotTrainArgs) -> dict:
    import json

    from pss.utils.common import dumps

    return json.loads(dumps(dataclasses.asdict(args)))


def _check_args(args: RobotTrainArgs) -> None:
    if args.server:
        check_server_url(args.server)
    for name, ok, expected in (
        ("episodes", args.episodes >= 1, "an integer >= 1"),
        ("waypoints_per_block", args.waypoints_per_block >= 1, "an integer >= 1"),
        (
            "gradient_steps_per_block",
            args.gradient_steps_per_block is None or args.gradient_steps_per_block >= 0,
            "a number >= 0",
        ),
        ("warmup_blocks", args.warmup_blocks is None or args.warmup_blocks >= 0, "an integer >= 0"),
        ("barrier_timeout_s", args.barrier_timeout_s > 0, "a positive number"),
        ("max_update_s", args.max_update_s > 0, "a positive number"),
        ("update_cost_s", args.update_cost_s >= 0, "a number >= 0"),
        ("inference_timeout_s", args.inference_timeout_s > 0, "a positive number"),
        ("waypoint_s", args.waypoint_s > 0, "a positive number"),
        ("max_waypoints", args.max_waypoints is None or args.max_waypoints >= 1, "an integer >= 1"),
    ):
        if not ok:
            raise PSSError(f"field '{name}' must be {expected}, got {getattr(args, name)!r}")


def build_training_session(args: RobotTrainArgs) -> TrainingSession:
    """Validate, lock the session folder, check a resume, then build the session (the lock is
    held by the returned session's ``lock`` until the process ends or it is released)."""
    args = with_family(args)
    _check_args(args)
    cfg = session_config(args)
    device = resolve_device(args.device)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    out = check_output_dir(
        args.run_dir or Path("runs") / "robot" / f"{task_spec(args.sim).name}-s{args.seed}",
        "run_dir",
    )
    gen, ck = load_base(cfg, device)
    try:
        return _session(args, cfg, device, out, gen, ck)
    except BaseException:
        gen.close()  # a served base's connection
        raise


def _session(args: RobotTrainArgs, cfg: TrainConfig, device, out: Path, gen, ck):
    """:func:`build_training_session` once its base is loaded."""
    if args.waypoints_per_block > gen.horizon:
        raise PSSError(
            f"field 'waypoints_per_block' is {args.waypoints_per_block}, but the base's chunks "
            f"hold {gen.horizon} actions; pass --waypoints-per-block {gen.horizon} or a base "
            "with a longer chunk (--checkpoint)"
        )
    clock = VirtualClock() if args.virtual_clock else RealClock()
    # checked before writing; it renders the camera a pixel learner observes
    robot = _robot(
        args, clock, gen, derive_seed(args.seed, "robot"), camera_options(gen, cfg.env_options())
    )
    if robot.spec.observation_spec.image_features and cfg.replay_capacity > ROBOT_FRAME_CAPACITY:
        # the frames grow as they are written, but a session that fills 1M transitions of 64 px
        # would hold 15 GB of them
        cfg = dataclasses.replace(cfg, replay_capacity=ROBOT_FRAME_CAPACITY)
    changes = FolderChanges(out)
    out.mkdir(parents=True, exist_ok=True)
    lock = RunLock(out)
    try:
        # the warm-up a session uses is recorded resolved: a later default changes no session
        args = dataclasses.replace(
            args, warmup_blocks=robot_warmup_blocks(args, robot.spec.max_waypoints)
        )
        record = config_record(cfg, ck, gen, robot=_robot_record(args))
        if (out / "config.json").exists() and (out / "checkpoints" / "latest.pt").exists():
            check_resume(
                read_json(out / "config.json", "session configuration"), record, RobotTrainArgs
            )
        write_json(out / "config.json", record)
        # a served base is probed through its server, with a probe's patience: its requests
        # carry up to max_rows rows, not a robot's one
        with gen.patient(PROBE_TIMEOUT_S) if hasattr(gen, "patient") else contextlib.nullcontext():
            basis = prepare_basis(cfg, gen, out)
        learner = make_learner(
            cfg,
            gen,
            basis,
            out,
            device,
            loop="robot",
            gradient_steps_per_step=args.gradient_steps_per_block,
            warmup_steps=args.warmup_blocks,
            # an adapter with cameras: SAC observes every feature it gives (the base reads its own)
            observation_spec=robot_obs
            if (robot_obs := robot.spec.observation_spec).image_features
            else None,
        )
    except BaseException as e:
        lock.release()
        if isinstance(e, PSSError):
            changes.undo()  # a refused session changes nothing on disk
        raise
    if args.operator == "console":
        operator = ConsoleOperator()
    else:
        operator = SimOperator(
            clock,
            args.reset_s,
            args.reset_jitter_s,
            {a: 8 for a in args.abort},
            seed=derive_seed(args.seed, "operator"),
        )
    policy = TimedPolicy(
        gen,
        clock,
        LatencyModel(args.latency_s, args.latency_jitter_s, args.spike_p, args.spike_s),
        PolicyFaults(die_at=args.die_at_query),
        args.inference_timeout_s,
        seed=derive_seed(args.seed, "latency"),
    )
    scfg = SessionConfig(
        episodes=args.episodes,
        waypoints_per_block=args.waypoints_per_block,
        max_updates_per_reset=args.max_updates_per_reset,
        max_update_s=args.max_update_s,
        barrier_timeout_s=args.barrier_timeout_s,
        reward=reward_shaping(cfg),
        seed=args.seed,
        progress=args.progress,
        overlap=args.overlap,
        update_cost_s=args.update_cost_s,
    )
    session = TrainingSession(robot, operator, clock, learner, policy, scfg, out)
    session.lock = lock
    session.changes = changes
    if isinstance(operator, ConsoleOperator):
        operator.session = session
    return session


def run_robot_train(args: RobotTrainArgs) -> None:
    session = build_training_session(args)
    try:
        res = session.run()  # releases the folder's lock however it ends
    except PSSError:
        if not session.changes.committed:  # refused at its resume (a damaged checkpoint)
            session.changes.undo()
        raise
    finally:
        session.policy.gen.close()  # a served base's connection
    n, s = res["episodes"], res["successes"]
    lo, hi = wilson_interval(s, n)
    print(
        f"session {session.run_dir}: {n} episodes, {s} successes ({s / max(n, 1):.2f} [{lo:.2f}, {hi:.2f}]); timing: pss robot report {session.run_dir}"
    )


def _served_for_deploy(args: RobotDeployArgs, device) -> Any:
    """The served base a deployment decodes through, or ``None`` for a local one: ``--server``,
    else the address a served session recorded (said on stderr, so it is never a surprise)."""
    url = args.server
    if url is None and not args.base:
        from pss.learning.run_folder import load_run_config

        url = load_run_config(Path(args.run_dir)).server  # type: ignore[arg-type]
        if url is not None:
            print(
                f"pss: the session was trained against the base served at {url}; decoding "
                "through it (--server URL for another address)",
                file=sys.stderr,
            )
    if url is None:
        return None
    from pss.generators.bases import load_frozen_base
    from pss.remote.generator import connect_base

    local = (
        load_frozen_base(args.sim, args.checkpoint, args.family, None, device)[0]
        if args.checkpoint
        else None
    )
    served, _ = connect_base(
        url,
        args.sim,
        args.family if args.base else None,
        None,
        args.inference_timeout_s,
        local=local,
        obs_map=args.obs_map or _recorded_map(args),
    )
    return served


def _recorded_map(args: RobotDeployArgs) -> str | None:
    """The observation map a served session was trained through (its ``config.json``)."""
    if args.base or args.run_dir is None:
        return None
    from pss.learning.run_folder import load_run_config

    return load_run_config(Path(args.run_dir)).obs_map


def _deploy_policy(args: RobotDeployArgs, device) -> tuple[Any, Any, Path, dict]:
    """``(base, noise function, default output folder, env options)`` of a deployment: the
    frozen base with prior noise, or a session's actor steering it (its checkpoint hash
    checked; the env options render the camera its actor observes)."""
    from pss.robot.deploy import prior_noise, steering_noise

    served = _served_for_deploy(args, device)
    if args.base:
        if served is not None:
            gen = served
        else:
            cfg = dataclasses.replace(
                preset(_default_preset(args.sim, args.family)),
                family=args.family,  # type: ignore[arg-type]
                checkpoint=args.checkpoint or _robot_base(args.sim, args.family),
            )
            gen, _ = load_base(cfg, device)
        noise = prior_noise(gen.noise_dim, derive_seed(args.seed, "deploy-prior"))
        return (
            gen,
            noise,
            Path(args.out or Path("runs") / "robot" / f"deploy-base-{task_spec(args.sim).name}"),
            camera_options(gen),  # a visual base (local or served) sees its camera
        )
    try:
        ta = load_actor(Path(args.run_dir), device, gen=served)  # type: ignore[arg-type]
    except BaseException:
        if served is not None:
            served.close()
        raise
    # the deployment's own complement stream, apart from the training run's
    latent = ta.latent.fork(derive_seed(args.seed, "deploy-complement"))
    noise = steering_noise(
        ta.actor, latent, derive_seed(args.seed, "deploy-actor"), args.deterministic
    )
    out = Path(args.out or Path(args.run_dir) / "deploy")  # type: ignore[arg-type]
    return ta.gen, noise, out, camera_options(ta.gen, ta.cfg.env_options())


def run_robot_deploy(args: RobotDeployArgs) -> dict:
    from pss.robot.deploy import DeployConfig, run_deployment

    args = with_family(args)
    device = resolve_device("cpu")
    if args.run_dir is None and not args.base:
        raise PSSError(
            "give a session folder RUN_DIR to deploy its actor, or --base for the frozen base"
        )
    if args.episodes < 1:
        raise PSSError(f"field 'episodes' must be an integer >= 1, got {args.episodes}")
    if args.server:
        check_server_url(args.server)
    clock = VirtualClock() if args.virtual_clock else RealClock()
    gen, noise, out, env_options = _deploy_policy(args, device)
    try:  # from here the base is open: a refusal closes it
        out = check_output_dir(out, "out")
        robot = _robot(args, clock, gen, derive_seed(args.seed, "deploy-robot"), env_options)
    except BaseException:
        gen.close()
        raise
    operator = (
        SimOperator(
            clock, args.reset_s, args.reset_jitter_s, seed=derive_seed(args.seed, "deploy-operator")
        )
        if args.operator == "sim"
        else ConsoleOperator()
    )
    policy = TimedPolicy(
        gen,
        clock,
        LatencyModel(args.latency_s, args.latency_jitter_s, args.spike_p, args.spike_s),
        PolicyFaults(die_at=args.die_at_query),
        timeout_s=args.inference_timeout_s,
        seed=derive_seed(args.seed, "deploy-latency"),
    )
    out.mkdir(parents=True, exist_ok=True)
    meta = {
        "latency_s": args.latency_s,
        "waypoint_s": args.waypoint_s,
        "max_in_flight": args.max_in_flight,
        "aggregate": args.aggregate,
        "policy": "frozen base" if args.base else f"actor of {args.run_dir}",
        "base": str(gen.metadata.get("checkpoint_hash", "")),
        "horizon": int(gen.horizon),
        "clock": "virtual" if args.virtual_clock else "real",
        "seed": args.seed,  # the trial seed: the scenes episode i faces
    }
    try:
        stats = run_deployment(
            robot,
            operator,
            clock,
            policy,
            noise,
            DeployConfig(
                args.episodes,
                args.max_in_flight,
                args.temperature,
                aggregate=args.aggregate,
                progress=args.progress,
            ),
            out / "deploy.jsonl",
        )
    except BaseException as e:  # deploy.json is written whatever happens, with the reason
        partial = getattr(e, "stats", None)
        stopped = partial.stopped if partial is not None else (str(e) or type(e).__name__)
        write_json(
            out / "deploy.json",
            {**(partial.summary() if partial else {}), **meta, "stopped": stopped},
        )
        raise
    finally:
        gen.close()  # a served base's connection
    summary = {**stats.summary(), **meta}
    write_json(out / "deploy.json", summary)
    print(
        f"{summary['policy']}: success {summary['successes']}/{summary['episodes']} = {summary['success_rate']:.2f} "
        f"[{summary['ci_low']:.2f}, {summary['ci_high']:.2f}] (Wilson 95%); {summary['idle_gaps']} idle gaps "
        f"(largest {summary['largest_gap_steps']} steps), {summary['episodes_without_motion']} episodes without "
        f"motion, mean ESS {summary['mean_ess']:.2f}, {summary['timeouts']} timeouts retried -> {out}/deploy.json"
    )
    return summary


__all__ = [
    "build_training_session",
    "run_robot_deploy",
    "run_robot_train",
    "session_config",
]


def run_robot_command(args: Any) -> None:
    """``pss robot train | deploy | report``."""
    from pss.robot.timing import run_robot_report

    if isinstance(args, RobotTrainArgs):
        run_robot_train(args)
    elif isinstance(args, RobotDeployArgs):
        run_robot_deploy(args)
    else:
        prof = run_robot_report(args)
        if "comparison" in prof:
            from pss.robot.timing import comparison_markdown

            print(comparison_markdown(prof["comparison"]), end="")
            print(f"-> {prof['comparison_dir']}/timing_comparison.md, timing_comparison.json")
            return
        out = args.out or args.session_dir[0]
        print(
            f"{prof['episodes']} episodes: interaction {prof['interaction_s'] / 60:.1f} min, reset + learning "
            f"{prof['reset_and_learning_s'] / 60:.1f} min, SAC update {1e3 * prof['mean_update_s_per_reset']:.0f} ms "
            f"per reset, added wait {prof['added_wait_s']:.1f} s -> {out}/timing.png, {out}/timing.json"
        )
