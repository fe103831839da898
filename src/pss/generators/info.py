"""``pss info CK``: family, dims, NFE and training metadata of a PSS or DPPO checkpoint."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import tyro

from pss.utils.fields import ranged


@dataclass
class InfoArgs:
    """Describe a generator checkpoint (PSS or DPPO format): family, dims, NFE, training metadata."""

    checkpoint: tyro.conf.Positional[Path]
    """Path of the checkpoint (.pt)."""
    json: bool = False
    """Print JSON instead of a table."""
    denoising_steps: ranged(int | None, ge=1) = None
    """DPPO checkpoints only: DDPM steps T (default 20, or 100 with Square's observation encoder)."""
    normalization: Path | None = None
    """DPPO checkpoints only: normalization.npz (default: the file next to the checkpoint)."""


def run_info(args: InfoArgs) -> None:
    from pss.generators.checkpoint import load_generator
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
