"""What a policy sees: an observation spec (feature name -> shape, dtype, kind) and observations
as dicts of arrays that follow it.

LeRobot's convention: the features are known before anything connects (a task, a generator's
checkpoint and ``pss serve``'s handshake all state them), and every observation is a dict keyed
by feature name. A flat state vector is the one-feature case, ``ObservationSpec.state(dim)``
(feature ``"state"``), so everything that took an ``[B, obs_dim]`` array still does: the
adapters below turn such an array into ``{"state": array}`` and back.

Kinds pick the encoder a network puts in front of a feature (``pss.rl.encoders``): ``vector``
features (state, goal, proprioception) are concatenated in spec order; ``image`` features
(``[H, W, C]`` uint8) are declared and stored at their own dtype, and need an image encoder.

This module sits at the bottom of the layers (numpy only) so that tasks, generators, the wire,
the replay and the robot runtime all read one definition.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from pss.errors import PSSError

Kind = Literal["vector", "image"]
KINDS: tuple[str, ...] = ("vector", "image")
DTYPES: tuple[str, ...] = ("float32", "uint8")
STATE = "state"
"""The feature name of a flat state vector (the one-feature case)."""

Observation = dict[str, np.ndarray]
"""One observation (``{name: [*shape]}``) or a batch of them (``{name: [B, *shape]}``)."""


@dataclass(frozen=True)
class Feature:
    """One named input: its shape without the batch axis, its dtype and its kind."""

    shape: tuple[int, ...]
    dtype: str = "float32"
    kind: Kind = "vector"

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise PSSError(f"feature kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if self.dtype not in DTYPES:
            raise PSSError(f"feature dtype must be one of {', '.join(DTYPES)}, got {self.dtype!r}")
        if not self.shape or not all(isinstance(n, int) and n >= 1 for n in self.shape):
            raise PSSError(f"feature shape must be one or more sizes >= 1, got {self.shape!r}")
        if self.kind == "vector" and len(self.shape) != 1:
            raise PSSError(f"a vector feature has shape [n], got {list(self.shape)}")
        if self.kind == "image" and (len(self.shape) != 3 or self.dtype != "uint8"):
            raise PSSError(
                f"an image feature is uint8 of shape [H, W, C], got {self.dtype} {list(self.shape)}"
            )

    @property
    def size(self) -> int:
        return math.prod(self.shape)

    def to_json(self) -> dict[str, Any]:
        return {"shape": list(self.shape), "dtype": self.dtype, "kind": self.kind}


class ObservationSpec(Mapping[str, Feature]):
    """An ordered, immutable mapping of feature names to :class:`Feature`.

    The order is the order in which vector features are concatenated, so two specs are equal only
    when their names, features and order agree.
    """

    def __init__(self, features: Mapping[str, Feature] | None = None, /, **named: Feature) -> None:
        items = dict(features or {})
        items.update(named)
        if not items:
            raise PSSError("an observation spec needs at least one feature")
        for name, feat in items.items():
            if not isinstance(name, str) or not name or name.strip() != name:
                raise PSSError(f"feature names are non-empty strings, got {name!r}")
            if not isinstance(feat, Feature):
                raise PSSError(f"feature '{name}' must be a Feature, got {type(feat).__name__}")
        self._features = items

    # constructors ------------------------------------------------------------------------------
    @classmethod
    def state(cls, dim: int) -> ObservationSpec:
        """The one-feature spec of a flat state vector ``[dim]``."""
        return cls({STATE: Feature((int(dim),))})

    @classmethod
    def named_or_state(cls, named: ObservationSpec | None, dim: int) -> ObservationSpec:
        """``named`` where features are named, else the flat state of ``dim`` (what a task or a
        robot that names none sees)."""
        return named if named is not None else cls.state(dim)

    @classmethod
    def vectors(cls, **dims: int) -> ObservationSpec:
        """Vector features by name, in the order given: ``vectors(state=10, goal=3)``."""
        return cls({name: Feature((int(n),)) for name, n in dims.items()})

    @classmethod
    def from_json(cls, data: Any, what: str = "observation spec") -> ObservationSpec:
        """Read :meth:`to_json`'s form (a file or a server may have sent it): one
        :class:`PSSError` line naming the field when it is malformed."""
        if not isinstance(data, Mapping) or not data:
            raise PSSError(f"{what} must be a non-empty mapping of feature names, got {data!r:.80}")
        out = {}
        for name, f in data.items():
            if not isinstance(f, Mapping) or not isinstance(f.get("shape"), list | tuple):
                raise PSSError(
                    f"{what}: feature '{name}' must be {{shape: [...], dtype, kind}}, got {f!r:.80}"
                )
            try:
                shape = tuple(int(n) for n in f["shape"])
            except (TypeError, ValueError):
                raise PSSError(
                    f"{what}: feature '{name}' shape must be integers, got {f['shape']!r:.80}"
                ) from None
            try:
                out[str(name)] = Feature(
                    shape, str(f.get("dtype", "float32")), f.get("kind", "vector")
                )
            except PSSError as e:
                raise PSSError(f"{what}: feature '{name}': {e}") from None
        return cls(out)

    def to_json(self) -> dict[str, Any]:
        return {name: f.to_json() for name, f in self.items()}

    # mapping -----------------------------------------------------------------------------------
    def __getitem__(self, name: str) -> Feature:
        return self._features[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._features)

    def __len__(self) -> int:
        return len(self._features)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ObservationSpec):
            return NotImplemented
        return list(self._features.items()) == list(other._features.items())

    def __hash__(self) -> int:
        return hash(tuple(self._features.items()))

    def __repr__(self) -> str:
        inner = ", ".join(f"{n}: {f.dtype}{list(f.shape)}" for n, f in self.items())
        return f"ObservationSpec({inner})"

    def describe(self) -> str:
        """One line for messages and tables: ``state float32[19], goal float32[3]``."""
        return ", ".join(f"{n} {f.dtype}{list(f.shape)}" for n, f in self.items())

    # what networks and generators read ---------------------------------------------------------
    @property
    def is_state(self) -> bool:
        """True for the one-feature flat state spec (what every built-in task has)."""
        return list(self._features) == [STATE] and self[STATE].kind == "vector"

    @property
    def vector_dim(self) -> int:
        """Total width of the vector features (what a vector encoder outputs)."""
        return sum(f.size for f in self.values() if f.kind == "vector")

    @property
    def image_features(self) -> tuple[str, ...]:
        return tuple(n for n, f in self.items() if f.kind == "image")

    def without_images(self) -> ObservationSpec:
        """The vector features only (what a state-conditioned base reads of a camera task)."""
        return ObservationSpec({n: f for n, f in self.items() if f.kind != "image"})

    def with_camera(self, camera: str, size: int) -> ObservationSpec:
        """This spec and ``image.<camera>`` uint8 ``[size, size, 3]`` after it (what an env
        made with ``camera=`` observes)."""
        return ObservationSpec(
            {**self, f"image.{camera}": Feature((int(size), int(size), 3), "uint8", "image")}
        )

    # adapters ----------------------------------------------------------------------------------
    def as_dict(
        self, obs: Observation | np.ndarray, *, batched: bool, what: str = "observation"
    ) -> Observation:
        """``obs`` as a dict following this spec, checked: a bare array is accepted for the
        one-feature spec (it is that feature). ``batched``: arrays carry a leading batch axis.
        A missing or extra feature, or a wrong shape, is one :class:`PSSError` line."""
        if not isinstance(obs, Mapping):
            if len(self) != 1:
                raise PSSError(
                    f"{what} must be a dict of features ({', '.join(self)}), got an array"
                )
            obs = {next(iter(self)): obs}
        missing = [n for n in self if n not in obs]
        extra = [n for n in obs if n not in self._features]
        if missing or extra:
            raise PSSError(
                f"{what} must hold the features {', '.join(self)}"
                + (f"; missing {', '.join(missing)}" if missing else "")
                + (f"; unknown {', '.join(map(str, extra))}" if extra else "")
            )
        out: Observation = {}
        batch = None
        for name, feat in self.items():
            a = np.asarray(obs[name])
            lead = a.shape[: max(a.ndim - len(feat.shape), 0)]
            if a.shape[len(lead) :] != feat.shape or len(lead) != (1 if batched else 0):
                want = ("[B, " if batched else "[") + ", ".join(map(str, feat.shape)) + "]"
                raise PSSError(
                    f"{what} feature '{name}' must have shape {want}, got {list(a.shape)}"
                )
            if batched:
                if batch is not None and lead[0] != batch:
                    raise PSSError(
                        f"{what} features disagree on the batch size ({batch} and {lead[0]} at '{name}')"
                    )
                batch = lead[0]
            if feat.dtype == "uint8":
                if a.dtype != np.uint8:
                    raise PSSError(f"{what} feature '{name}' must be uint8, got {a.dtype}")
            else:
                if not np.issubdtype(a.dtype, np.number) and a.dtype != np.bool_:
                    raise PSSError(f"{what} feature '{name}' must be numbers, got {a.dtype}")
                a = a.astype(np.float32, copy=False)
            out[name] = a
        return out

    def vector_part(self, obs: Observation) -> np.ndarray:
        """The vector features of a checked (batched) observation, concatenated in spec order:
        ``[B, vector_dim]`` float32 (``[vector_dim]`` unbatched). What a state-conditioned
        generator and a vector encoder consume."""
        parts = [obs[n] for n, f in self.items() if f.kind == "vector"]
        if not parts:
            raise PSSError(f"observation spec ({self.describe()}) has no vector feature")
        if len(parts) == 1:
            return np.asarray(parts[0], dtype=np.float32)
        return np.concatenate(parts, axis=-1).astype(np.float32, copy=False)

    def split(self, flat: np.ndarray) -> Observation:
        """The inverse of :meth:`vector_part` for a spec of vector features only: ``[..., n]``
        cut into its features in spec order (a simulator's one vector, named)."""
        if self.image_features:
            raise PSSError(f"observation spec ({self.describe()}) has image features to split")
        flat = np.asarray(flat)
        if flat.shape[-1] != self.vector_dim:
            raise PSSError(
                f"a vector of width {flat.shape[-1]} cannot be split into ({self.describe()})"
            )
        out, i = {}, 0
        for name, f in self.items():
            out[name] = flat[..., i : i + f.size]
            i += f.size
        return out


def with_batch_axis(obs: Observation | np.ndarray) -> Observation | np.ndarray:
    """One observation (a dict, or the flat state) as a batch of one."""
    if isinstance(obs, Mapping):
        return {n: np.asarray(a)[None] for n, a in obs.items()}
    return np.asarray(obs)[None]


def copied(obs: Observation | np.ndarray, dtype: Any = np.float32) -> Observation | np.ndarray:
    """A copy of an observation (a dict, or the flat state), float features as ``dtype`` and
    uint8 features kept uint8."""

    def one(a: Any) -> np.ndarray:
        a = np.asarray(a)
        return a.copy() if a.dtype == np.uint8 else a.astype(dtype, copy=True)

    if isinstance(obs, Mapping):
        return {n: one(a) for n, a in obs.items()}
    return one(obs)
