"""The ``pss`` command. Subcommands are derived from typed dataclasses (tyro), so
``pss <command> --help`` documents every field with its default."""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tyro

from pss.errors import PSSError


# ---------------------------------------------------------------------------------- info
@dataclass
class InfoArgs:
    """Describe a generator checkpoint (PSS or DPPO format): family, dims, NFE, training metadata."""

    checkpoint: tyro.conf.Positional[Path]
    """Path of the checkpoint (.pt)."""
    json: bool = False
    """Print JSON instead of a table."""
    denoising_steps: int | None = None
    """DPPO checkpoints only: DDPM steps T (default 20, or 100 with Square's observation encoder)."""
    normalization: Path | None = None
    """DPPO checkpoints only: normalization.npz (default: the file next to the checkpoint)."""


def run_info(args: InfoArgs) -> None:
    from pss.generators import load_generator
    from pss.utils.common import dumps

    gen = load_generator(
        args.checkpoint, denoising_steps=args.denoising_steps, normalization=args.normalization
    )
    d = gen.describe()
    d["checkpoint"] = str(args.checkpoint)
    if args.json:
        print(dumps(d))
        return
    from rich.console import Console
    from rich.table import Table

    t = Table(title=str(args.checkpoint), show_header=False)
    for k in (
        "family",
        "obs_dim",
        "noise_dim",
        "horizon",
        "action_dim",
        "nfe",
        "parameters",
        "has_normalization",
    ):
        t.add_row(k, str(d[k]))
    s = d["config"]["sampler"]
    if d["family"] == "diffusion":
        t.add_row(
            "sampler",
            f"DDIM {s['ddim_steps']} steps of DDPM T={s['denoising_steps']}, x0 clamp {s['denoised_clip']}",
        )
    else:
        t.add_row("sampler", f"Euler {s['flow_steps']} steps, time scale {s['flow_time_scale']}")
    for k, v in d["metadata"].items():
        t.add_row(f"meta.{k}", str(v))
    Console().print(t)


# ---------------------------------------------------------------------------------- pretrain
def _pretrain_cls() -> type:
    from pss.generators.pretrain import PretrainConfig

    return PretrainConfig


def run_pretrain(cfg: Any) -> None:
    from pss.generators.pretrain import pretrain

    best = pretrain(cfg)
    print(f"best checkpoint: {best}")


# ---------------------------------------------------------------------------------- demos
def _demos_cls() -> type:
    from pss.scripted.collect import DemosConfig

    return DemosConfig


def run_demos(cfg: Any) -> None:
    from pss.scripted.collect import collect_demos
    from pss.utils.common import dumps

    summary = collect_demos(cfg)
    print(dumps(summary))


# ---------------------------------------------------------------------------------- convert
def _convert_cls() -> type:
    from pss.data.robomimic_hdf5 import ConvertConfig

    return ConvertConfig


def run_convert(cfg: Any) -> None:
    from pss.data.robomimic_hdf5 import convert_robomimic
    from pss.utils.common import dumps

    print(dumps(convert_robomimic(cfg)))


# ---------------------------------------------------------------------------------- eval
@dataclass
class EvalArgs:
    """Evaluate a frozen base with prior noise (--checkpoint, or the built-in base of --task),
    or a training run's actor (RUN_DIR): success rate, Wilson 95% interval, mean length, steps/s."""

    run_dir: tyro.conf.Positional[Path | None] = None
    """A training run folder (pss train); omit to evaluate a frozen base."""
    checkpoint: Path | None = None
    """Generator checkpoint (PSS or DPPO format); default: the built-in base of --task."""
    task: str | None = None
    """Task to evaluate on (default: the task recorded in the checkpoint or run)."""
    family: str = "diffusion"
    """Built-in base family when --checkpoint is omitted (diffusion or flow)."""
    episodes: int = 200
    n_envs: int = 4
    """Parallel environment workers."""
    seed: int = 0
    best: bool = False
    """RUN_DIR only: evaluate the best checkpoint instead of the latest."""
    end_on_success: bool = True
    """End an episode at its first success (False keeps DPPO's never-ending episodes)."""
    normalization: Path | None = None
    """DPPO checkpoints: normalization.npz (default: the file next to the checkpoint)."""
    device: str = "cpu"
    json: bool = False
    """Print the result as JSON."""
    progress: bool = True


def run_eval(args: EvalArgs) -> None:
    from pss.utils.common import dumps

    if args.episodes < 1:
        raise PSSError(f"field 'episodes' must be >= 1, got {args.episodes}")
    if args.run_dir is not None:
        from pss.experiments.runner import evaluate_run

        res = evaluate_run(
            args.run_dir,
            episodes=args.episodes,
            n_envs=args.n_envs,
            seed=args.seed,
            best=args.best,
            device=args.device,
            progress=args.progress,
        )
    else:
        res = evaluate_base(args)
    if args.json:
        print(dumps(res))
    else:
        print(
            f"{res['task']}: success {res['success_rate']:.3f} [{res['ci_low']:.3f}, {res['ci_high']:.3f}] "
            f"over {res['episodes']} episodes, mean length {res['mean_length']:.1f}, "
            f"{res['env_steps_per_s']:.0f} env steps/s"
        )


def evaluate_base(args: EvalArgs) -> dict:
    from pss.experiments.bases import load_frozen_base
    from pss.experiments.evaluate import evaluate, generator_policy
    from pss.utils.common import resolve_device

    gen, ck, task = load_frozen_base(
        args.task, args.checkpoint, args.family, args.normalization, resolve_device(args.device)
    )
    res = evaluate(
        task,
        generator_policy(gen, args.seed),
        gen.horizon,
        gen.normalization,
        episodes=args.episodes,
        n_envs=args.n_envs,
        seed=args.seed,
        end_on_success=args.end_on_success,
        progress=args.progress,
    ).to_dict()
    res.update(
        checkpoint=str(ck),
        family=gen.family,
        checkpoint_hash=gen.metadata.get("checkpoint_hash"),
        data=gen.metadata.get("dataset"),
    )
    return res


# ---------------------------------------------------------------------------------- probe
def _probe_cls() -> type:
    from pss.experiments.probe import ProbeConfig

    return ProbeConfig


def run_probe_cmd(cfg: Any) -> None:
    from pss.experiments.bases import load_frozen_base
    from pss.experiments.probe import run_probe
    from pss.utils.common import dumps, resolve_device

    gen, _, task = load_frozen_base(
        cfg.task, cfg.checkpoint, cfg.family, None, resolve_device(cfg.device)
    )
    spec = run_probe(
        gen,
        task,
        cfg.out,
        cfg.n,
        cfg.delta,
        cfg.k,
        cfg.seed,
        cfg.n_envs,
        cfg.basis,
        cfg.max_batch,
        progress=cfg.progress,
    )
    if cfg.json:
        print(dumps(spec.to_json()))
    else:
        e = spec.energy
        print(
            f"D={spec.dim}  E(2)={e[min(1, spec.dim - 1)]:.3f}  E(4)={e[min(3, spec.dim - 1)]:.3f}  "
            f"E({cfg.k})={spec.energy_at(min(cfg.k, spec.dim)):.3f} (isotropic {min(cfg.k, spec.dim) / spec.dim:.3f})  "
            f"{spec.seconds:.2f} s -> {cfg.out}/spectrum.json, spectrum.png, basis.npz"
        )


# ---------------------------------------------------------------------------------- train
def run_train(cfg: Any) -> None:
    from pss.experiments.runner import train

    out = train(cfg)
    if not cfg.estimate_only:
        print(f"run folder: {out}")


def _train_union() -> Any:
    from typing import Annotated, Union

    from pss.experiments.presets import PRESETS

    return Union[
        tuple(  # noqa: UP007
            Annotated[type(f()), tyro.conf.subcommand(name, default=f(), description=doc)]
            for name, (doc, f) in PRESETS.items()
        )
    ]


# ---------------------------------------------------------------------------------- sweep
def _sweep_cls() -> type:
    from pss.experiments.sweep import SweepArgs

    return SweepArgs


def run_sweep_cmd(args: Any) -> int:
    from pss.experiments.sweep import run_sweep, summary_lines

    status = run_sweep(args)
    print("\n".join(summary_lines(status)))
    failed = [rid for rid, st in status.items() if st["state"] == "failed"]
    if failed:
        print(
            f"pss: {len(failed)} run(s) failed: {', '.join(failed)}; rerun to retry",
            file=sys.stderr,
        )
        return 1
    return 0


# ---------------------------------------------------------------------------------- report
def _report_cls() -> type:
    from pss.experiments.report import ReportArgs

    return ReportArgs


def run_report_cmd(args: Any) -> None:
    from pss.experiments.report import build_report

    out = build_report(args)
    print(f"report: {out}/report.md, {out}/report.html")


# ---------------------------------------------------------------------------------- robot
def _robot_union() -> Any:
    from typing import Annotated, Union

    from pss.robot.commands import RobotDeployArgs, RobotTrainArgs
    from pss.robot.timing import RobotReportArgs

    return Union[  # noqa: UP007
        Annotated[RobotTrainArgs, tyro.conf.subcommand("train")],
        Annotated[RobotDeployArgs, tyro.conf.subcommand("deploy")],
        Annotated[RobotReportArgs, tyro.conf.subcommand("report")],
    ]


def run_robot_cmd(args: Any) -> None:
    from pss.robot.commands import (
        RobotDeployArgs,
        RobotTrainArgs,
        run_robot_deploy,
        run_robot_train,
    )
    from pss.robot.timing import run_robot_report

    if isinstance(args, RobotTrainArgs):
        run_robot_train(args)
    elif isinstance(args, RobotDeployArgs):
        run_robot_deploy(args)
    else:
        prof = run_robot_report(args)
        out = args.out or args.session_dir
        print(
            f"{prof['episodes']} episodes: interaction {prof['interaction_s'] / 60:.1f} min, reset + learning "
            f"{prof['reset_and_learning_s'] / 60:.1f} min, SAC update {1e3 * prof['mean_update_s_per_reset']:.0f} ms "
            f"per reset, added wait {prof['added_wait_s']:.1f} s -> {out}/timing.png, {out}/timing.json"
        )


def _serve_cls() -> type:
    from pss.robot.server import ServeArgs

    return ServeArgs


def run_serve_cmd(args: Any) -> None:
    from pss.robot.server import run_serve

    run_serve(args)


# ---------------------------------------------------------------------------------- demo
def _demo_cls() -> type:
    from pss.experiments.demo import DemoConfig

    return DemoConfig


def run_demo(cfg: Any) -> None:
    from pss.experiments.demo import run_demo as go

    go(cfg)


def commands() -> dict[str, tuple[Any, Callable[[Any], None], str]]:
    """Subcommand name -> (config type, handler, one-line description)."""
    return {
        "demo": (
            _demo_cls(),
            run_demo,
            "The whole path on the built-in Fetch base: eval, probe, PSS-SAC, eval, table.",
        ),
        "demos": (
            _demos_cls(),
            run_demos,
            "Collect scripted demonstrations from six operators of mixed skill.",
        ),
        "convert-robomimic": (
            _convert_cls(),
            run_convert,
            "Convert a robomimic HDF5 file to DPPO's npz layout.",
        ),
        "pretrain": (
            _pretrain_cls(),
            run_pretrain,
            "Train a diffusion or flow base on a DPPO-format dataset.",
        ),
        "info": (InfoArgs, run_info, "Describe a generator checkpoint."),
        "eval": (EvalArgs, run_eval, "Evaluate a frozen base or a training run."),
        "probe": (
            _probe_cls(),
            run_probe_cmd,
            "Measure the decoder-response spectrum and write a steering basis.",
        ),
        "train": (
            _train_union(),
            run_train,
            "Online SAC on the latent (PSS or full) from a named preset.",
        ),
        "sweep": (
            _sweep_cls(),
            run_sweep_cmd,
            "Run a named sweep (presets x seeds x overrides) locally or on Ray; resumable.",
        ),
        "robot": (
            _robot_union(),
            run_robot_cmd,
            "The robot learning system on a simulated robot: train, deploy (async), report (timing).",
        ),
        "serve": (
            _serve_cls(),
            run_serve_cmd,
            "Serve a frozen generator over websockets (msgpack) for robots and remote clients.",
        ),
        "report": (
            _report_cls(),
            run_report_cmd,
            "The paper's tables and figures (report.md, report.html) from run or sweep folders.",
        ),
    }


def main(argv: list[str] | None = None) -> int:
    from typing import Annotated, Union

    cmds = commands()
    union = Union[
        tuple(  # noqa: UP007
            Annotated[t, tyro.conf.subcommand(name, description=desc)]
            for name, (t, _, desc) in cmds.items()
        )
    ]
    try:
        cfg = tyro.cli(
            tyro.conf.OmitSubcommandPrefixes[union],  # type: ignore[valid-type]
            prog="pss",
            description="PSS: Principal Steering Subspaces for frozen generative robot policies.",
            args=argv,
        )
    except SystemExit as e:  # --help or a parse error: tyro already printed it
        return int(e.code or 0)
    from pss.experiments.runner import TrainConfig

    if isinstance(cfg, TrainConfig):
        handler = run_train
    elif type(cfg).__module__ in ("pss.robot.commands", "pss.robot.timing"):
        handler = run_robot_cmd
    else:
        handler = next(
            h
            for name, (t, h, _) in cmds.items()
            if name not in ("train", "robot") and isinstance(cfg, t)
        )
    try:
        rc = handler(cfg)
    except PSSError as e:
        print(f"pss: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("pss: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
