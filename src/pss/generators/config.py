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
class VisionConfig:
    """The image encoder of a visual base (docs/visual.md): a camera frame and a few state
    entries (the robot's own state and the goal, never the object's) become the condition of
    the same DDIM / Euler decoders.

    Each convolution is 3x3 with GroupNorm and Mish, the last is followed by a spatial softmax
    (keypoint coordinates, as robomimic's ``VisualCore`` and Diffusion Policy's image encoder
    do) and a linear projection to ``features`` numbers."""

    camera: str = "external_camera_0"
    """The camera whose frames the base reads: its feature is ``image.<camera>``."""
    image_size: int = 64
    """Side of the square frame, in pixels."""
    channels: tuple[int, ...] = (16, 32, 32)
    """Output channels of each convolution (the default trains about twice as fast on this CPU
    as three of 32 at strides 2, 2, 1, docs/visual.md)."""
    strides: tuple[int, ...] = (2, 2, 2)
    """Stride of each convolution (one per entry of ``channels``)."""
    groups: int = 8
    """GroupNorm groups (Diffusion Policy replaces BatchNorm with GroupNorm: EMA-friendly)."""
    keypoints: int = 32
    """Spatial-softmax keypoints; each gives an expected (x, y)."""
    features: int = 64
    """Width of the image features after the projection."""
    state_indices: tuple[int, ...] = ()
    """Entries of the ``state`` vector the base reads beside the frame (empty: none)."""

    @property
    def feature(self) -> str:
        """The observation feature of the frame."""
        return f"image.{self.camera}"

    @property
    def cond_dim(self) -> int:
        """Width of the condition the decoder sees: image features, then the state entries."""
        return self.features + len(self.state_indices)


@dataclass(frozen=True)
class GeneratorConfig:
    family: Family = "diffusion"
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    sampler: SamplerConfig = field(default_factory=SamplerConfig)
    vision: VisionConfig | None = None
    """Present for a visual base: it conditions on a camera frame and ``vision.state_indices``
    of the state (``backbone.obs_dim`` stays the width of the whole state vector)."""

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
            vision = d.get("vision")
            if vision is not None:
                vision = dict(vision)
                for k in ("channels", "strides", "state_indices"):
                    vision[k] = tuple(vision.get(k) or ())
                vision = VisionConfig(**vision)
            return cls(
                family=d["family"],
                backbone=BackboneConfig(**bb),
                sampler=SamplerConfig(**d["sampler"]),
                vision=vision,
            )
        except (KeyError, TypeError) as e:
            raise PSSError(
                f"generator config is malformed ({e}); expected family/backbone/sampler[/vision]"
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
