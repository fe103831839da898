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


def commands() -> dict[str, tuple[type, Callable[[Any], None]]]:
    """Subcommand name -> (config dataclass, handler)."""
    return {
        "pretrain": (_pretrain_cls(), run_pretrain),
        "info": (InfoArgs, run_info),
    }


def main(argv: list[str] | None = None) -> int:
    cmds = commands()
    try:
        cfg = tyro.extras.subcommand_cli_from_dict(
            {name: cls for name, (cls, _) in cmds.items()},
            prog="pss",
            description="PSS: Principal Steering Subspaces for frozen generative robot policies.",
            args=argv,
        )
    except SystemExit as e:  # --help or a parse error: tyro already printed it
        return int(e.code or 0)
    handler = next(h for cls, h in cmds.values() if isinstance(cfg, cls))
    try:
        handler(cfg)
    except PSSError as e:
        print(f"pss: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("pss: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
