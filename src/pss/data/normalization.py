"""Min/max normalization to [-1, 1], exactly as DPPO's robomimic pipeline applies it.

``x -> 2 (x - min) / (max - min + 1e-6) - 1`` (DPPO ``process_robomimic_dataset.py``), and the
inverse used by the environment wrapper to turn a normalized action back into a robot command.
Statistics are accumulated from +/-inf (DPPO's early script started from 0, which silently
clipped the range of all-positive or all-negative dimensions).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pss.errors import PSSError

EPS = 1e-6
KEYS = ("obs_min", "obs_max", "action_min", "action_max")


def minmax(arrays: Iterable[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per-column min and max over a sequence of ``[T_i, d]`` arrays, starting from +/-inf."""
    lo: np.ndarray | None = None
    hi: np.ndarray | None = None
    for a in arrays:
        a = np.asarray(a, dtype=np.float64)
        if a.ndim != 2 or a.shape[0] == 0:
            continue
        if lo is None:
            lo = np.full(a.shape[1], np.inf)
            hi = np.full(a.shape[1], -np.inf)
        lo = np.minimum(lo, a.min(axis=0))
        hi = np.maximum(hi, a.max(axis=0))  # type: ignore[arg-type]
    if lo is None or hi is None:
        raise PSSError("cannot compute normalization statistics from an empty dataset")
    return lo, hi


@dataclass(frozen=True)
class Normalization:
    """Observation and action statistics. Arrays are float64 of shape [obs_dim] / [action_dim]."""

    obs_min: np.ndarray
    obs_max: np.ndarray
    action_min: np.ndarray
    action_max: np.ndarray

    def __post_init__(self) -> None:
        for name in KEYS:
            v = np.asarray(getattr(self, name), dtype=np.float64).reshape(-1)
            if not np.all(np.isfinite(v)):
                raise PSSError(f"normalization field '{name}' has non-finite entries")
            object.__setattr__(self, name, v)
        if self.obs_min.shape != self.obs_max.shape:
            raise PSSError(
                f"normalization: obs_min has shape {self.obs_min.shape} but obs_max {self.obs_max.shape}"
            )
        if self.action_min.shape != self.action_max.shape:
            raise PSSError(
                "normalization: action_min has shape "
                f"{self.action_min.shape} but action_max {self.action_max.shape}"
            )

    # ------------------------------------------------------------------ properties
    @property
    def obs_dim(self) -> int:
        return int(self.obs_min.shape[0])

    @property
    def action_dim(self) -> int:
        return int(self.action_min.shape[0])

    def check_action_range(self, what: str = "normalization") -> None:
        """Raise if an action dimension has zero range: its unnormalization would be constant.

        Observation dimensions with zero range are legal (DPPO maps them to -1); actions are not,
        because the robot could then never move along that dimension.
        """
        rng = self.action_max - self.action_min
        bad = np.flatnonzero(rng <= 0)
        if bad.size:
            raise PSSError(
                f"{what}: action dimension(s) {bad.tolist()} have zero range "
                "(action_max == action_min); the demonstrations never vary them"
            )

    # ------------------------------------------------------------------ maps
    def normalize_obs(self, obs: np.ndarray) -> np.ndarray:
        return (2.0 * (obs - self.obs_min) / (self.obs_max - self.obs_min + EPS) - 1.0).astype(
            np.float32
        )

    def normalize_action(self, action: np.ndarray) -> np.ndarray:
        return (
            2.0 * (action - self.action_min) / (self.action_max - self.action_min + EPS) - 1.0
        ).astype(np.float32)

    def unnormalize_action(self, action: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`normalize_action`: ``[-1, 1] -> [action_min, action_max]``."""
        a = np.asarray(action, dtype=np.float64)
        return (a + 1.0) / 2.0 * (self.action_max - self.action_min + EPS) + self.action_min

    def unnormalize_obs(self, obs: np.ndarray) -> np.ndarray:
        o = np.asarray(obs, dtype=np.float64)
        return (o + 1.0) / 2.0 * (self.obs_max - self.obs_min + EPS) + self.obs_min

    # ------------------------------------------------------------------ io
    def to_dict(self) -> dict[str, list[float]]:
        return {k: getattr(self, k).tolist() for k in KEYS}

    @classmethod
    def from_dict(cls, d: dict) -> Normalization:
        missing = [k for k in KEYS if k not in d]
        if missing:
            raise PSSError(f"normalization statistics lack key(s) {missing}; expected {list(KEYS)}")
        return cls(**{k: np.asarray(d[k], dtype=np.float64) for k in KEYS})

    @classmethod
    def from_data(cls, states: np.ndarray, actions: np.ndarray) -> Normalization:
        """Statistics of raw ``states [N, obs_dim]`` and ``actions [N, action_dim]``."""
        omin, omax = minmax([states])
        amin, amax = minmax([actions])
        return cls(omin, omax, amin, amax)

    def digest(self) -> str:
        """A short hash of the four statistics: a server and its clients compare it to know that
        they normalize alike."""
        import hashlib

        h = hashlib.sha256()
        for k in KEYS:
            h.update(np.ascontiguousarray(getattr(self, k), np.float64).tobytes())
        return h.hexdigest()[:16]

    def save(self, path: str | Path) -> None:
        np.savez(path, **{k: getattr(self, k) for k in KEYS})

    @classmethod
    def load(cls, path: str | Path) -> Normalization:
        from pss.utils.common import load_npz

        arrays = load_npz(path, "normalization file (DPPO's normalization.npz)", KEYS)
        return cls.from_dict(arrays)
