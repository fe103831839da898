"""Typed configuration of a generator: backbone shape and sampler. Defaults are the paper's.

Architectures of the paper's Table I (docs/design.md):

| task   | td | mlp_dims | cond_mlp   | DDPM T |
|--------|----|----------|------------|--------|
| lift   | 16 | 512 x 3  | -          | 20     |
| can    | 16 | 512 x 3  | -          | 20     |
| square | 32 | 1024 x 3 | [512, 64]  | 100    |
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

from pss.errors import PSSError

Family = Literal["diffusion", "flow"]


@dataclass(frozen=True)
class BackboneConfig:
    """Shape of DPPO's ``DiffusionMLP``."""

    obs_dim: int = 19
    """Observation width (19 Lift, 23 Can/Square)."""
    horizon: int = 4
    """Action-chunk length H."""
    action_dim: int = 7
    """Action width A (OSC_POSE delta + gripper)."""
    time_dim: int = 16
    """Width of the sinusoidal time embedding."""
    mlp_dims: tuple[int, ...] = (512, 512, 512)
    """Hidden widths of the residual MLP (1 + 2 per residual block)."""
    cond_mlp_dims: tuple[int, ...] = ()
    """Widths of the optional observation encoder (Square: 512 64); empty = none."""
    activation: str = "Mish"
    residual: bool = True
    use_layernorm: bool = False

    @property
    def noise_dim(self) -> int:
        return self.horizon * self.action_dim


@dataclass(frozen=True)
class SamplerConfig:
    """How noise becomes a chunk. Only the fields of the generator's family are used."""

    denoising_steps: int = 20
    """Diffusion: DDPM training steps T (Lift/Can 20, Square 100)."""
    ddim_steps: int = 8
    """Diffusion: deterministic DDIM steps (NFE), 'leading' spacing."""
    denoised_clip: float = 1.0
    """Diffusion: clamp of the predicted x0 at every DDIM step (epsilon recomputed from it)."""
    flow_steps: int = 8
    """Flow: fixed Euler steps (NFE) from tau=0 (noise) to tau=1 (action)."""
    flow_time_scale: float = 1.0
    """Flow: the network receives tau * flow_time_scale as its (continuous) time input."""
    clip: float = 1.0
    """Final clamp of the decoded chunk (both families)."""


@dataclass(frozen=True)
class GeneratorConfig:
    family: Family = "diffusion"
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    sampler: SamplerConfig = field(default_factory=SamplerConfig)

    @property
    def nfe(self) -> int:
        return self.sampler.ddim_steps if self.family == "diffusion" else self.sampler.flow_steps

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GeneratorConfig:
        try:
            bb = dict(d["backbone"])
            for k in ("mlp_dims", "cond_mlp_dims"):
                bb[k] = tuple(bb.get(k) or ())
            return cls(
                family=d["family"],
                backbone=BackboneConfig(**bb),
                sampler=SamplerConfig(**d["sampler"]),
            )
        except (KeyError, TypeError) as e:
            raise PSSError(
                f"generator config is malformed ({e}); expected family/backbone/sampler"
            ) from e


ARCHITECTURES: dict[str, dict[str, Any]] = {
    "lift": dict(time_dim=16, mlp_dims=(512, 512, 512), cond_mlp_dims=(), denoising_steps=20),
    "can": dict(time_dim=16, mlp_dims=(512, 512, 512), cond_mlp_dims=(), denoising_steps=20),
    "square": dict(
        time_dim=32, mlp_dims=(1024, 1024, 1024), cond_mlp_dims=(512, 64), denoising_steps=100
    ),
    # A smaller backbone for CPU-scale experiments (Fetch, smoke tests): same module layout.
    "small": dict(time_dim=16, mlp_dims=(256, 256, 256), cond_mlp_dims=(), denoising_steps=20),
}


def architecture(name: str) -> dict[str, Any]:
    """The backbone/sampler fields of a named architecture (``lift``, ``can``, ``square``, ``small``)."""
    try:
        return dict(ARCHITECTURES[name])
    except KeyError:
        raise PSSError(f"unknown architecture '{name}'; known: {sorted(ARCHITECTURES)}") from None
