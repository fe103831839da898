"""``pss probe``: measure a base's decoder-response spectrum on a task and write a steering basis
(``spectrum.json``, ``spectrum.png``, ``basis.npz``; the work is in ``pss.steering.measure``)."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from pss.errors import PSSError
from pss.steering.basis import BasisKind
from pss.utils.fields import ranged
from pss.utils.paths import check_output_dir


@dataclass
class ProbeConfig:
    """Measure how the frozen decoder's chunks respond to its initial noise (paper Eq. fd)."""

    out: Path
    """Output folder for spectrum.json, spectrum.png and basis.npz."""
    checkpoint: Path | None = None
    """Generator checkpoint (default: the built-in base of --task)."""
    task: str | None = None
    """Task whose rollouts provide the probe states (default: the checkpoint's)."""
    family: str = "diffusion"
    """Built-in base family when --checkpoint is omitted."""
    server: str | None = None
    """Probe the base served at ws://HOST:PORT (pss serve) instead of a local one: no checkpoint
    is needed; the task defaults to the one the server announces."""
    normalization: Path | None = None
    """The base's normalization.npz: a DPPO checkpoint's (default: next to it), or with --server
    for a server that does not announce it."""
    server_timeout_s: ranged(float, gt=0) = 30.0
    """With --server: seconds to wait for one decode."""
    obs_map: str | None = None
    """With --server: an observation map (a .json/.toml file, or a shipped map: openpi-libero,
    openpi-aloha, fetch-pi0-libero) for a server with its own request layout, such as an
    openpi pi0 server: its keys, image sizes and layouts, prompt, noise shape and the action
    columns the robot uses (docs/remote-policies.md)."""
    states: Path | None = None
    """Probe on recorded observations instead of rollouts (a robot with no simulator): an .npz
    with a 'state' array [M, obs_dim] or one array [M, ...] per feature of the base; N of its
    rows are drawn (seeded). Normalized as the base reads them, unless --states-raw."""
    states_raw: bool = False
    """The --states file holds raw observations (the robot's units): normalize them with the
    base's statistics."""
    n: ranged(int, ge=1) = 64
    """Probe states N."""
    delta: ranged(float, gt=0) = 0.05
    """Finite-difference step."""
    k: ranged(int, ge=1) = 8
    """Controlled directions marked on the plot and kept in basis.npz."""
    basis: BasisKind = "top"
    """Basis kind saved in basis.npz: top, random or least."""
    method: Literal["fd", "jacobian", "sketch"] = "fd"
    """How the responses are measured: fd (forward differences, N (D + 1) decodes, the
    paper's), jacobian (exact, forward-mode autodiff; a local torch base), or sketch (a served
    base: 2 + directions + 2k decodes per state; its error is in benchmarks/probe.py)."""
    directions: ranged(int, ge=1) = 64
    """With --method sketch: Gaussian directions per state."""
    seed: int = 0
    n_envs: ranged(int, ge=1) = 4
    max_batch: ranged(int, ge=1) = 8192
    """Largest decode batch (bounds memory); N (D + 1) rows are split into such chunks. On a
    GPU the probe raises it to what the device's free memory holds."""
    device: str = "cpu"
    json: bool = False
    """Print spectrum.json."""
    progress: bool = True
    """Show a progress bar over the probe-state rollouts (the slow part on robosuite)."""


def run_probe_command(cfg: ProbeConfig) -> dict:
    """Validate ``cfg``, probe, write the files; returns ``spectrum.json``'s content."""
    from pss.generators.bases import load_frozen_base
    from pss.steering.measure import run_probe
    from pss.utils.common import resolve_device

    for name, ok, expected in (
        ("n", cfg.n >= 1, "an integer >= 1"),
        ("delta", cfg.delta > 0, "a positive number"),
        ("k", cfg.k >= 1, "an integer >= 1"),
        ("n_envs", cfg.n_envs >= 1, "an integer >= 1"),
        ("max_batch", cfg.max_batch >= 1, "an integer >= 1"),
        ("directions", cfg.directions >= 1, "an integer >= 1"),
    ):
        if not ok:
            raise PSSError(f"field '{name}' must be {expected}, got {getattr(cfg, name)!r}")
    check_output_dir(cfg.out, "out")
    if cfg.server is not None:
        from pss.remote.generator import connect_base

        if cfg.checkpoint is not None:
            raise PSSError(
                "give either --checkpoint (a local base) or --server (a served one), not both"
            )
        gen, task = connect_base(
            cfg.server,
            cfg.task,
            None,
            cfg.normalization,
            cfg.server_timeout_s,
            obs_map=cfg.obs_map,
        )
    else:
        gen, _, task = load_frozen_base(
            cfg.task, cfg.checkpoint, cfg.family, cfg.normalization, resolve_device(cfg.device)
        )
    try:
        if cfg.k > gen.noise_dim:
            raise PSSError(
                f"field 'k' must be <= the base's noise dimension D={gen.noise_dim}, got {cfg.k}"
            )
        states = None
        if cfg.states is not None:
            from pss.steering.measure import recorded_states

            states = recorded_states(gen, cfg.states, cfg.n, cfg.seed, cfg.states_raw)
        elif cfg.states_raw:
            raise PSSError("--states-raw describes a --states file; give --states FILE.npz")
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
            states=states,
            method=cfg.method,
            directions=cfg.directions,
        )
    finally:
        gen.close()
    return spec.to_json()


def run_probe_cli(cfg: ProbeConfig) -> None:
    """``pss probe``: probe, then print E(k) (or the whole spectrum as JSON)."""
    from pss.utils.common import dumps

    spec = run_probe_command(cfg)
    if cfg.json:
        print(dumps(spec))
        return
    e = spec["energy"]
    d, k = len(e), min(cfg.k, len(e))
    print(
        f"D={d}  E(2)={e[min(1, d - 1)]:.3f}  E(4)={e[min(3, d - 1)]:.3f}  "
        f"E({k})={e[k - 1]:.3f} (isotropic {k / d:.3f})  {spec.get('method', 'fd')}, "
        f"{spec.get('decodes', 0):,} decodes, {spec.get('seconds', 0.0):.2f} s "
        f"-> {cfg.out}/spectrum.json, spectrum.png, basis.npz"
    )
    pooled = spec.get("pooled_directions")
    if pooled is not None and pooled < d:
        print(
            f"pss probe: note: N x directions = {pooled:,} < D = {d:,}, so the sketched basis "
            f"lies in the span of the sampled directions; pass --directions >= {-(-d // cfg.n)} "
            "to span the noise space (docs/remote-policies.md)",
            file=sys.stderr,
        )
