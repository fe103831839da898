"""DPPO's dataset layout and the action-chunk windows a generator trains on.

``train.npz`` / ``val.npz`` hold concatenated trajectories (DPPO ``process_robomimic_dataset.py``)::

    states [N, obs_dim]  actions [N, action_dim]  rewards [N]  terminals [N]  traj_lengths [n_traj]

and ``normalization.npz`` the min/max statistics. When the statistics file is present the arrays
are the *normalized* ones (DPPO's convention); without it they are raw and PSS computes the
statistics (from +/-inf) and normalizes them itself. A training window is ``H`` consecutive
actions starting at step ``i`` of a trajectory, with ``i + H <= length``: windows never cross a
trajectory boundary (DPPO ``StitchedSequenceDataset``). The condition is the state at ``i``.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from pss.data.normalization import Normalization
from pss.errors import PSSError

REQUIRED = ("states", "actions", "traj_lengths")


class DatasetError(PSSError):
    """A dataset file that is missing, malformed, or does not match what it is used for."""


@dataclass(frozen=True)
class Trajectories:
    """Concatenated trajectories. ``states [N, obs_dim]``, ``actions [N, A]``, ``rewards [N]``,
    ``terminals [N]`` (bool), ``traj_lengths [n_traj]`` summing to N."""

    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminals: np.ndarray
    traj_lengths: np.ndarray
    images: np.ndarray | None = None
    """uint8 ``[N, S, S, 3]``: the camera frame at each state (a visual dataset), or None."""

    def __post_init__(self) -> None:
        n = int(np.sum(self.traj_lengths))
        names = ("states", "actions", "rewards", "terminals")
        for name in names + (("images",) if self.images is not None else ()):
            arr = getattr(self, name)
            if arr.shape[0] != n:
                raise DatasetError(
                    f"dataset field '{name}' has {arr.shape[0]} rows but traj_lengths sum to {n}"
                )
        if self.states.ndim != 2 or self.actions.ndim != 2:
            raise DatasetError(
                f"dataset fields 'states' and 'actions' must be 2-D [N, dim], got "
                f"{self.states.shape} and {self.actions.shape}"
            )
        if np.any(self.traj_lengths <= 0):
            raise DatasetError("dataset field 'traj_lengths' must be positive integers")

    @property
    def n_traj(self) -> int:
        return int(len(self.traj_lengths))

    @property
    def n_steps(self) -> int:
        return int(self.states.shape[0])

    @property
    def obs_dim(self) -> int:
        return int(self.states.shape[1])

    @property
    def action_dim(self) -> int:
        return int(self.actions.shape[1])

    @property
    def offsets(self) -> np.ndarray:
        """``[n_traj + 1]`` start index of each trajectory, then N."""
        return np.concatenate([[0], np.cumsum(self.traj_lengths)]).astype(np.int64)

    def select(self, traj_indices: np.ndarray) -> Trajectories:
        """The trajectories at ``traj_indices`` (in that order)."""
        off = self.offsets
        rows = (
            np.concatenate([np.arange(off[i], off[i + 1]) for i in traj_indices])
            if len(traj_indices)
            else np.zeros(0, np.int64)
        )
        return Trajectories(
            self.states[rows],
            self.actions[rows],
            self.rewards[rows],
            self.terminals[rows],
            self.traj_lengths[np.asarray(traj_indices, dtype=np.int64)],
            None if self.images is None else self.images[rows],
        )

    def trajectory(self, i: int) -> dict[str, np.ndarray]:
        off = self.offsets
        s = slice(off[i], off[i + 1])
        return {"states": self.states[s], "actions": self.actions[s], "rewards": self.rewards[s]}

    @staticmethod
    def concat(parts: list[Trajectories]) -> Trajectories:
        with_images = [p.images is not None for p in parts]
        if any(with_images) and not all(with_images):
            raise DatasetError("trajectories with and without images cannot be concatenated")
        return Trajectories(
            *(
                np.concatenate([getattr(p, k) for p in parts])
                for k in ("states", "actions", "rewards", "terminals", "traj_lengths")
            ),
            np.concatenate([p.images for p in parts]) if parts and all(with_images) else None,
        )


def load_npz(path: str | Path) -> Trajectories:
    """Read a DPPO ``train.npz``/``val.npz``; one clear error per missing key."""
    from pss.errors import PSSError
    from pss.utils.common import load_npz as read_arrays

    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"dataset file '{path}' does not exist")
    try:
        f = read_arrays(path, "dataset file")
    except PSSError as e:
        raise DatasetError(str(e)) from None
    missing = [k for k in REQUIRED if k not in f]
    if missing:
        raise DatasetError(
            f"'{path}' lacks key(s) {missing}; DPPO's layout has states, actions, rewards, "
            f"terminals, traj_lengths (found {sorted(f)})"
        )
    try:
        states = np.asarray(f["states"], dtype=np.float32)
        actions = np.asarray(f["actions"], dtype=np.float32)
        n = states.shape[0]
        rewards = (
            np.asarray(f["rewards"], np.float32) if "rewards" in f else np.zeros(n, np.float32)
        )
        terminals = np.asarray(f["terminals"], bool) if "terminals" in f else np.zeros(n, bool)
        lengths = np.asarray(f["traj_lengths"], dtype=np.int64).reshape(-1)
    except (ValueError, TypeError, IndexError) as e:
        raise DatasetError(f"'{path}' holds arrays of the wrong type or shape ({e})") from None
    for name, arr in (("states", states), ("actions", actions)):
        if not np.all(np.isfinite(arr)):
            raise DatasetError(f"'{path}': field '{name}' contains NaN or inf")
    try:
        return Trajectories(states, actions, rewards, terminals, lengths)
    except DatasetError as e:
        raise DatasetError(f"'{path}': {e}") from None


def save_npz(path: str | Path, traj: Trajectories) -> None:
    """Write DPPO's layout (compressed, like DPPO's script)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(
        tmp,
        states=traj.states.astype(np.float32),
        actions=traj.actions.astype(np.float32),
        rewards=traj.rewards.astype(np.float32),
        terminals=traj.terminals.astype(bool),
        traj_lengths=traj.traj_lengths.astype(np.int64),
    )
    tmp.replace(path)


def window_starts(traj_lengths: np.ndarray, horizon: int) -> np.ndarray:
    """Global start indices of every length-``horizon`` window inside one trajectory, ``[W]``."""
    starts = []
    off = 0
    for length in np.asarray(traj_lengths, dtype=np.int64):
        if length >= horizon:
            starts.append(np.arange(off, off + length - horizon + 1))
        off += int(length)
    return np.concatenate(starts) if starts else np.zeros(0, np.int64)


def split_trajectories(
    n_traj: int, val_fraction: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Seeded split of whole trajectories: ``(train_idx, val_idx)``, each sorted."""
    if not 0.0 <= val_fraction < 1.0:
        raise DatasetError(f"val_split must be in [0, 1), got {val_fraction}")
    perm = np.random.default_rng(seed).permutation(n_traj)
    n_val = int(round(n_traj * val_fraction))
    if val_fraction > 0 and n_traj > 1:
        n_val = max(1, min(n_val, n_traj - 1))
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])


@dataclass(frozen=True)
class Dataset:
    """Normalized train/val trajectories and the statistics that normalized them."""

    train: Trajectories
    val: Trajectories
    normalization: Normalization
    source: str
    val_from: str  # "val.npz" | "split" | "none"
    content_hash: str

    @property
    def obs_dim(self) -> int:
        return self.train.obs_dim

    @property
    def action_dim(self) -> int:
        return self.train.action_dim


def _looks_minmax_normalized(a: np.ndarray, tol: float = 1e-3) -> bool:
    """True when every non-constant column of ``a [N, d]`` has min -1 and max +1 (to ``tol``):
    the signature of min/max-normalized data, which raw states or actions practically never
    have in every dimension at once."""
    if a.ndim != 2 or a.shape[0] < 2:
        return False
    lo, hi = a.min(0), a.max(0)
    varying = hi - lo > tol
    if not varying.any():
        return False
    return bool(np.all(np.abs(lo[varying] + 1) <= tol) and np.all(np.abs(hi[varying] - 1) <= tol))


def load_images(directory: str | Path, camera: str, n_steps: int) -> np.ndarray:
    """``DIR/images.npz``'s ``image.<camera>``: uint8 ``[n_steps, S, S, 3]``, row i the frame at
    train.npz's state i (what ``pss demos --camera`` writes)."""
    from pss.utils.common import load_npz as read_arrays

    path = Path(directory) / "images.npz"
    feature = f"image.{camera}"
    if not path.is_file():
        raise DatasetError(
            f"dataset '{directory}' has no images.npz; collect it with "
            f"`pss demos --camera {camera}` (a visual base trains on its frames)"
        )
    try:
        f = read_arrays(path, "dataset images")
    except PSSError as e:
        raise DatasetError(str(e)) from None
    if feature not in f:
        raise DatasetError(f"'{path}' lacks '{feature}' (found {', '.join(sorted(f))})")
    img = np.asarray(f[feature])
    if img.dtype != np.uint8 or img.ndim != 4 or img.shape[-1] != 3 or img.shape[1] != img.shape[2]:
        raise DatasetError(
            f"'{path}': field '{feature}' must be uint8 [N, S, S, 3], got {img.dtype} {list(img.shape)}"
        )
    if img.shape[0] != n_steps:
        raise DatasetError(
            f"'{path}': field '{feature}' has {img.shape[0]} frames but train.npz has "
            f"{n_steps} states"
        )
    return img


def load_dataset(
    directory: str | Path, val_split: float = 0.1, seed: int = 0, camera: str | None = None
) -> Dataset:
    """Load ``DIR/train.npz`` (+ ``val.npz``, ``normalization.npz`` when present), normalized.

    Without ``val.npz`` a seeded ``val_split`` fraction of whole trajectories is held out.
    ``camera``: also read ``images.npz``'s frames of that camera (a visual base's data); they
    follow their states through the split.
    """
    d = Path(directory)
    if not d.is_dir():
        raise DatasetError(f"dataset directory '{d}' does not exist")
    train = load_npz(d / "train.npz")
    if camera is not None:
        train = replace(train, images=load_images(d, camera, train.n_steps))
    val_path = d / "val.npz"
    val: Trajectories | None = None
    if val_path.is_file() and camera is not None:
        raise DatasetError(
            f"dataset '{d}': images.npz holds train.npz's frames only, so a visual base "
            "splits its validation from train.npz; move val.npz away"
        )
    if val_path.is_file():
        val = load_npz(val_path)
        if val.n_traj == 0 or val.n_steps == 0:
            val = None
        elif (val.obs_dim, val.action_dim) != (train.obs_dim, train.action_dim):
            raise DatasetError(
                f"'{val_path}' has obs/action dims {val.obs_dim}/{val.action_dim} but train.npz "
                f"{train.obs_dim}/{train.action_dim}"
            )
    norm_path = d / "normalization.npz"
    if norm_path.is_file():
        norm = Normalization.load(norm_path)
        if (norm.obs_dim, norm.action_dim) != (train.obs_dim, train.action_dim):
            raise DatasetError(
                f"'{norm_path}' is for obs/action dims {norm.obs_dim}/{norm.action_dim} but "
                f"train.npz has {train.obs_dim}/{train.action_dim}"
            )
        for name, arr in (("states", train.states), ("actions", train.actions)):
            m = float(np.abs(arr).max()) if arr.size else 0.0
            if m > 1.0 + 1e-3:
                raise DatasetError(
                    f"'{d / 'train.npz'}': field '{name}' reaches |x| = {m:.3g} although "
                    "normalization.npz is present; DPPO stores normalized arrays in [-1, 1] "
                    "(remove normalization.npz to let PSS normalize raw data)"
                )
    else:
        parts = [train] + ([val] if val is not None else [])
        for name, arr in (("states", train.states), ("actions", train.actions)):
            if _looks_minmax_normalized(arr):
                raise DatasetError(
                    f"'{d / 'train.npz'}': every dimension of '{name}' spans exactly [-1, 1], as "
                    "DPPO's normalized arrays do, but normalization.npz is missing; add the "
                    "normalization.npz they were normalized with (normalizing them again would "
                    "train on the wrong scale), or pass raw data"
                )
        norm = Normalization.from_data(
            np.concatenate([p.states for p in parts]), np.concatenate([p.actions for p in parts])
        )

        def _norm(t: Trajectories) -> Trajectories:
            return replace(
                t, states=norm.normalize_obs(t.states), actions=norm.normalize_action(t.actions)
            )

        train = _norm(train)
        val = _norm(val) if val is not None else None
    norm.check_action_range(f"dataset '{d}'")
    if val is not None:
        val_from = "val.npz"
    elif val_split > 0 and train.n_traj > 1:
        tr, va = split_trajectories(train.n_traj, val_split, seed)
        train, val = train.select(tr), train.select(va)
        val_from = "split"
    else:
        val = train.select(np.zeros(0, np.int64))
        val_from = "none"
    h = hashlib.sha256()
    for name in ("train.npz", "val.npz", "normalization.npz") + (
        ("images.npz",) if camera is not None else ()
    ):
        if (d / name).is_file():
            h.update((d / name).read_bytes())
    return Dataset(train, val, norm, str(d), val_from, h.hexdigest()[:16])


class WindowBatches:
    """Random access to ``(obs [B, obs_dim], chunk [B, H, A])`` training windows as tensors;
    with ``image_feature`` (a visual dataset) ``obs`` is ``{"state": [B, obs_dim],
    image_feature: uint8 [B, S, S, 3]}``, the frame at the window's first state."""

    def __init__(
        self,
        traj: Trajectories,
        horizon: int,
        device: torch.device | str = "cpu",
        image_feature: str | None = None,
    ) -> None:
        self.horizon = horizon
        self.image_feature = image_feature
        if image_feature is not None and traj.images is None:
            raise DatasetError(f"'{image_feature}' was asked for, but the data has no images")
        self.images = (
            torch.as_tensor(traj.images, device=device) if image_feature is not None else None
        )
        self.states = torch.as_tensor(traj.states, dtype=torch.float32, device=device)
        self.actions = torch.as_tensor(traj.actions, dtype=torch.float32, device=device)
        self.starts = torch.as_tensor(window_starts(traj.traj_lengths, horizon), device=device)
        self._offsets = torch.arange(horizon, device=device)

    def __len__(self) -> int:
        return int(self.starts.shape[0])

    def get(self, idx: torch.Tensor) -> tuple[torch.Tensor | dict, torch.Tensor]:
        """Windows ``idx [B]`` (indices into the window list) -> ``(obs, chunk)``."""
        s = self.starts[idx]
        chunk = self.actions[s[:, None] + self._offsets]
        if self.images is None:
            return self.states[s], chunk
        return {"state": self.states[s], self.image_feature: self.images[s]}, chunk
