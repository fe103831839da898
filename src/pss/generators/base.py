"""The generator contract: a frozen decoder ``f(s, w)`` from observation and initial noise to a
normalized action chunk (paper Sec. III-A).

Every generator is deterministic given ``(s, w)``, batched, returns the normalized chunk clamped
to ``[-1, 1]``, runs without autograd on its own device, and validates its inputs with one clear
error naming the argument and the expected shape.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch
from torch import Tensor

from pss.data.normalization import Normalization
from pss.errors import PSSError
from pss.observation import ObservationSpec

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
    def observation_spec(self) -> ObservationSpec:
        """The features ``decode`` conditions on (pss.observation); ``obs_dim`` is the width of
        their vector part. A flat-state base has ``ObservationSpec.state(obs_dim)``."""
        ...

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


def conditioning(spec: ObservationSpec, obs: ArrayLike | dict) -> ArrayLike:
    """What a state-conditioned decoder reads of an observation: a dict following ``spec``
    becomes its vector features concatenated in spec order (``[B, obs_dim]``); an array (the
    flat state, or the vector part already) passes through for :func:`as_batch` to check."""
    if not isinstance(obs, Mapping):
        return obs
    return spec.vector_part(checked_features(spec, obs))


def checked_features(spec: ObservationSpec, obs: Mapping) -> dict[str, np.ndarray]:
    """A batch's features that ``spec`` names, as numpy, checked against it (one
    :class:`GeneratorInputError` line); the others (a camera SAC observes, say) are not the
    base's input and are left out."""
    mine = {
        k: v.detach().cpu().numpy() if isinstance(v, Tensor) else v
        for k, v in obs.items()
        if k in spec
    }
    try:
        return spec.as_dict(mine, batched=True, what="argument 'obs'")
    except PSSError as e:
        raise GeneratorInputError(str(e)) from None


def base_inputs(gen: Any, obs: ArrayLike | dict) -> ArrayLike | dict[str, np.ndarray]:
    """What ``gen`` decodes from a batch of observations, as numpy: the vector part ``[B,
    obs_dim]`` for a state base (:func:`conditioning`), the dict of its own features (its
    camera's frames among them) for a base that reads images."""
    spec = observation_spec_of(gen)
    if not spec.image_features or not isinstance(obs, Mapping):
        return np.asarray(conditioning(spec, obs), np.float32)
    return {
        k: np.array(v.detach().cpu().numpy() if isinstance(v, Tensor) else v)
        for k, v in obs.items()
        if k in spec
    }


def take_rows(obs: np.ndarray | Mapping[str, np.ndarray], rows: Any) -> Any:
    """Rows of a batch of observations (an array or a dict of arrays)."""
    if isinstance(obs, Mapping):
        return {k: v[rows] for k, v in obs.items()}
    return obs[rows]


def concat_rows(parts: list) -> Any:
    """Batches of observations (arrays, or dicts of arrays with the same keys) one after another."""
    if parts and isinstance(parts[0], Mapping):
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return np.concatenate(parts)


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


def batch_size(obs: ArrayLike | dict) -> int:
    """Rows of a batched observation (an array ``[B, ...]`` or a dict of them); -1 when it
    has no batch axis (the decode's check then names the shape)."""
    first = next(iter(obs.values()), None) if isinstance(obs, Mapping) else obs
    return int(first.shape[0]) if first is not None and first.ndim >= 2 else -1


def spec_of(metadata: dict[str, Any], obs_dim: int) -> ObservationSpec:
    """A base's observation spec: the one its metadata records (``observation_spec``), or the
    flat state of ``obs_dim`` (every checkpoint written before specs)."""
    rec = metadata.get("observation_spec")
    if rec is None:
        return ObservationSpec.state(obs_dim)
    spec = ObservationSpec.from_json(rec, "the base's observation_spec")
    if spec.vector_dim != obs_dim:
        raise PSSError(
            f"the base's observation_spec ({spec.describe()}) does not add up to its obs_dim {obs_dim}"
        )
    return spec


def observation_spec_of(gen: Any) -> ObservationSpec:
    """``gen.observation_spec``, or the flat state of ``gen.obs_dim`` for a generator written
    to the protocol before observation specs (what it conditions on is then that vector)."""
    spec = getattr(gen, "observation_spec", None)
    return spec if isinstance(spec, ObservationSpec) else ObservationSpec.state(gen.obs_dim)


def bind_observation_spec(gen: Any, spec: ObservationSpec, where: str = "the base") -> None:
    """Have a flat-state base read a task's named vector features: their concatenation in
    ``spec``'s order is the state it was trained on (the task states that order, e.g. the
    Fetch observation then the goal). Recorded as ``gen.metadata["observation_spec"]``; a base
    that already names other features, or a width that differs, is one line."""
    own = observation_spec_of(gen)
    if own == spec:
        return
    # the vector features are bound; a camera the task adds is SAC's, the base's own frames
    # come from the env it is run in (camera_options)
    vectors, own_vectors = spec.without_images(), own.without_images()
    if own_vectors == vectors:
        return
    if not own_vectors.is_state or vectors.vector_dim != own_vectors.vector_dim:
        raise PSSError(
            f"{where} conditions on ({own.describe()}), but the task gives ({spec.describe()})"
        )
    frames = {n: own[n] for n in own.image_features}
    gen.metadata["observation_spec"] = ObservationSpec({**vectors, **frames}).to_json()


def camera_options(gen: Any, options: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """``make_env``'s keywords for an env that ``gen`` runs in: ``options`` (SAC's camera, say)
    and, for a base that reads a frame (a visual base), its camera at its frame size. An env
    renders one camera, so a second one is one line naming ``camera``."""
    out = dict(options or {})
    frames = observation_spec_of(gen).image_features
    if not frames:
        return out
    if len(frames) > 1:
        raise PSSError(
            f"the base reads {len(frames)} cameras ({', '.join(frames)}); an env renders one"
        )
    camera, size = frames[0].removeprefix("image."), observation_spec_of(gen)[frames[0]].shape[0]
    asked = out.get("camera")
    if asked is not None and (asked, out.get("image_size", 64)) != (camera, size):
        raise PSSError(
            f"field 'camera': the base reads {frames[0]} at {size}x{size}, but "
            f"{asked} at {out.get('image_size', 64)} px was asked for; an env renders one camera "
            f"(use --camera {camera} --image-size {size}, or leave --camera out)"
        )
    return {**out, "camera": camera, "image_size": int(size)}


def check_decode_inputs(gen: Generator, obs: ArrayLike, noise: ArrayLike) -> tuple[Tensor, Tensor]:
    """Validate ``obs`` (``[B, obs_dim]``, or a dict following ``gen.observation_spec``) and
    ``noise [B, D]`` for ``gen``; return device tensors (the observation's vector part)."""
    if isinstance(obs, Mapping):  # only a dict needs the spec: an array is the vector part already
        obs = conditioning(observation_spec_of(gen), obs)
    o = as_batch(obs, "obs", gen.obs_dim, device=gen.device)
    w = as_batch(noise, "noise", gen.noise_dim, device=gen.device, batch=o.shape[0])
    return o, w
