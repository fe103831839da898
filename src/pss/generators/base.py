"""The generator contract: a frozen decoder ``f(s, w)`` from observation and initial noise to a
normalized action chunk (paper Sec. III-A).

Every generator is deterministic given ``(s, w)``, batched, returns the normalized chunk clamped
to ``[-1, 1]``, runs without autograd on its own device, and validates its inputs with one clear
error naming the argument and the expected shape.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch
from torch import Tensor

from pss.data.normalization import Normalization
from pss.errors import PSSError

ArrayLike = Tensor | np.ndarray


class GeneratorInputError(PSSError):
    """A ``decode``/``sample`` argument of the wrong shape, dtype or value."""


@runtime_checkable
class Generator(Protocol):
    """``decode(obs [B, obs_dim], noise [B, D]) -> chunk [B, H, A]`` in normalized units.

    Everything the probe, the builder and the loops read of a base is declared here, so a
    served policy (:class:`pss.remote.generator.RemoteGenerator`) steers like a local one.
    """

    obs_dim: int
    noise_dim: int
    """D, the flat width of the initial noise ``w`` (paper Sec. III-A)."""
    horizon: int
    action_dim: int
    device: torch.device
    family: str
    """``"diffusion"``, ``"flow"``, or what a server announces (``"remote"`` when it does not)."""
    normalization: Normalization | None
    """The statistics the chunk and the observation are normalized with (``None``: none known)."""
    metadata: dict[str, Any]
    """Provenance; ``metadata["checkpoint_hash"]`` ties a basis and a run folder to the base."""

    @property
    def noise_shape(self) -> tuple[int, ...]:
        """The noise as the decoder sees it (``(H, A)`` for DPPO's MLPs); its product is D."""
        ...

    @property
    def nfe(self) -> int:
        """Decoder network evaluations per decode (0 when unknown, e.g. a served policy)."""
        ...

    def decode(self, obs: ArrayLike, noise: ArrayLike) -> Tensor:
        """Deterministic decode of caller-supplied noise; ``[B, H, A]`` clamped to [-1, 1]."""
        ...

    def sample(self, obs: ArrayLike, generator: torch.Generator | None = None) -> Tensor:
        """Decode with fresh prior noise ``w ~ N(0, I_D)`` drawn from ``generator``."""
        ...

    def close(self) -> None:
        """Release what the base holds (a served base's connection; nothing for a local one)."""
        ...


def as_batch(
    value: ArrayLike,
    name: str,
    width: int,
    *,
    device: torch.device,
    dtype: torch.dtype = torch.float32,
    batch: int | None = None,
) -> Tensor:
    """Validate a ``[B, width]`` floating, finite array and return it as a tensor on ``device``.

    Raises :class:`GeneratorInputError` naming ``name`` and the expected shape.
    """
    expected = f"[{'B' if batch is None else batch}, {width}]"
    if isinstance(value, np.ndarray):
        if not np.issubdtype(value.dtype, np.floating):
            raise GeneratorInputError(
                f"argument '{name}' must be a floating array of shape {expected}, got dtype {value.dtype}"
            )
        t = torch.from_numpy(np.ascontiguousarray(value))
    elif isinstance(value, Tensor):
        if not value.is_floating_point():
            raise GeneratorInputError(
                f"argument '{name}' must be a floating tensor of shape {expected}, got dtype {value.dtype}"
            )
        t = value
    else:
        raise GeneratorInputError(
            f"argument '{name}' must be a torch.Tensor or numpy array of shape {expected}, "
            f"got {type(value).__name__}"
        )
    if t.ndim != 2 or t.shape[1] != width or (batch is not None and t.shape[0] != batch):
        raise GeneratorInputError(
            f"argument '{name}' must have shape {expected}, got {list(t.shape)}"
        )
    t = t.to(device=device, dtype=dtype)
    if not bool(torch.isfinite(t).all()):
        raise GeneratorInputError(f"argument '{name}' contains NaN or inf")
    return t


def check_decode_inputs(gen: Generator, obs: ArrayLike, noise: ArrayLike) -> tuple[Tensor, Tensor]:
    """Validate ``obs [B, obs_dim]`` and ``noise [B, D]`` for ``gen``; return device tensors."""
    o = as_batch(obs, "obs", gen.obs_dim, device=gen.device)
    w = as_batch(noise, "noise", gen.noise_dim, device=gen.device, batch=o.shape[0])
    return o, w
