"""Replay of latent transitions ``(s, a, r, s', d)`` with ``d`` true only for real termination
(never for time-limit truncation). For PSS ``a`` is z, for full latent it is w."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from pss.errors import PSSError


@dataclass(frozen=True)
class Batch:
    """Tensors with leading shape ``[..., B]``: obs, action, reward, next_obs, done (float)."""

    obs: Tensor
    action: Tensor
    reward: Tensor
    next_obs: Tensor
    done: Tensor

    def __getitem__(self, i) -> Batch:
        return Batch(self.obs[i], self.action[i], self.reward[i], self.next_obs[i], self.done[i])


class ReplayBuffer:
    """A ring buffer of fixed capacity, stored as tensors on ``device``."""

    def __init__(
        self, capacity: int, obs_dim: int, act_dim: int, device: torch.device | str = "cpu"
    ) -> None:
        if capacity < 1:
            raise PSSError(f"field 'replay_capacity' must be >= 1, got {capacity}")
        self.capacity, self.device = int(capacity), torch.device(device)
        z = lambda *s: torch.zeros(*s, dtype=torch.float32, device=self.device)  # noqa: E731
        self.obs, self.next_obs = z(capacity, obs_dim), z(capacity, obs_dim)
        self.action, self.reward, self.done = z(capacity, act_dim), z(capacity), z(capacity)
        self.ptr = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(self, obs, action, reward, next_obs, done) -> None:
        """Append a batch of transitions (``[n, ...]`` arrays), overwriting the oldest."""
        arrays = [
            torch.as_tensor(np.asarray(x), dtype=torch.float32, device=self.device)
            for x in (obs, action, reward, next_obs, done)
        ]
        n = arrays[0].shape[0]
        idx = (torch.arange(n, device=self.device) + self.ptr) % self.capacity
        for buf, x in zip(
            (self.obs, self.action, self.reward, self.next_obs, self.done), arrays, strict=True
        ):
            buf[idx] = x
        self.ptr = (self.ptr + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(
        self, n_batches: int, batch_size: int, generator: torch.Generator | None = None
    ) -> Batch:
        """``n_batches`` batches at once, shapes ``[n_batches, batch_size, ...]`` (uniform, with replacement)."""
        if self.size == 0:
            raise PSSError("cannot sample from an empty replay buffer")
        idx = torch.randint(
            0, self.size, (n_batches, batch_size), generator=generator, device=self.device
        )
        return Batch(
            self.obs[idx], self.action[idx], self.reward[idx], self.next_obs[idx], self.done[idx]
        )

    # io ---------------------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """The filled part as an ``.npz`` (written aside, then renamed into place)."""
        from pss.utils.common import save_npz

        n = self.size
        save_npz(
            path,
            obs=self.obs[:n].cpu().numpy(),
            action=self.action[:n].cpu().numpy(),
            reward=self.reward[:n].cpu().numpy(),
            next_obs=self.next_obs[:n].cpu().numpy(),
            done=self.done[:n].cpu().numpy(),
            ptr=self.ptr,
            size=n,
            capacity=self.capacity,
        )

    def load(self, path: str | Path) -> None:
        """Read a file :meth:`save` wrote (``allow_pickle=False``); a damaged file, or one of
        another buffer shape, is one :class:`PSSError` line."""
        from pss.utils.common import load_npz

        keys = ("obs", "action", "reward", "next_obs", "done", "ptr", "size", "capacity")
        f = load_npz(path, "replay file", keys)
        try:
            n, ptr, cap = int(f["size"]), int(f["ptr"]), int(f["capacity"])
        except (TypeError, ValueError):
            raise PSSError(
                f"replay file '{path}' is damaged (its counters are not numbers)"
            ) from None
        shapes_ok = (
            cap == self.capacity
            and f["obs"].shape == (n, self.obs.shape[1])
            and f["next_obs"].shape == (n, self.obs.shape[1])
            and f["action"].shape == (n, self.action.shape[1])
            and f["reward"].shape == (n,)
            and f["done"].shape == (n,)
            and 0 <= ptr < max(cap, 1)
            and n <= cap
        )
        if not shapes_ok:
            raise PSSError(
                f"replay file '{path}' does not match this run's buffer (capacity "
                f"{self.capacity}, obs {self.obs.shape[1]}, action {self.action.shape[1]})"
            )
        for name in ("obs", "action", "reward", "next_obs", "done"):
            getattr(self, name)[:n] = torch.as_tensor(f[name], device=self.device)
        self.ptr, self.size = ptr, n
