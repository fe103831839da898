"""Replay of latent transitions ``(s, a, r, s', d)`` with ``d`` true only for real termination
(never for time-limit truncation). For PSS ``a`` is z, for full latent it is w.

Observations follow an :class:`~pss.observation.ObservationSpec`: one tensor per feature at the
feature's dtype (float32 vector features on ``device``; uint8 image features in host memory, a
quarter of float32's bytes, moved to ``device`` per sampled batch)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from pss.errors import PSSError
from pss.observation import STATE, ObservationSpec
from pss.rl.encoders import ObsTensor, map_obs


@dataclass(frozen=True)
class Batch:
    """Tensors with leading shape ``[..., B]``: obs, action, reward, next_obs, done (float).
    ``obs`` and ``next_obs`` are ``{feature: tensor}`` (or one tensor for a one-feature spec)."""

    obs: ObsTensor
    action: Tensor
    reward: Tensor
    next_obs: ObsTensor
    done: Tensor

    def map(self, fn: Callable[[Tensor], Tensor]) -> Batch:
        """``fn`` applied to every tensor, observation features included."""
        return Batch(
            map_obs(self.obs, fn),
            fn(self.action),
            fn(self.reward),
            map_obs(self.next_obs, fn),
            fn(self.done),
        )

    def __getitem__(self, i) -> Batch:
        return self.map(lambda x: x[i])


class ReplayBuffer:
    """A ring buffer of fixed capacity, stored as tensors (see the module docstring)."""

    def __init__(
        self,
        capacity: int,
        obs_spec: ObservationSpec,
        act_dim: int,
        device: torch.device | str = "cpu",
    ) -> None:
        if capacity < 1:
            raise PSSError(f"field 'replay_capacity' must be >= 1, got {capacity}")
        if not isinstance(obs_spec, ObservationSpec):
            raise PSSError(
                f"ReplayBuffer takes an ObservationSpec, got {type(obs_spec).__name__} "
                "(a flat state of width n is ObservationSpec.state(n))"
            )
        self.capacity, self.device, self.spec = int(capacity), torch.device(device), obs_spec
        z = lambda *s: torch.zeros(*s, dtype=torch.float32, device=self.device)  # noqa: E731

        def feature_store(f) -> Tensor:
            if f.dtype == "uint8":
                return torch.zeros(capacity, *f.shape, dtype=torch.uint8)
            return z(capacity, *f.shape)

        self.obs = {n: feature_store(f) for n, f in obs_spec.items()}
        self.next_obs = {n: feature_store(f) for n, f in obs_spec.items()}
        self.action, self.reward, self.done = z(capacity, act_dim), z(capacity), z(capacity)
        self.ptr = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(self, obs, action, reward, next_obs, done) -> None:
        """Append a batch of transitions (``[n, ...]`` arrays; observations a dict following the
        spec, or one array for a one-feature spec), overwriting the oldest."""
        obs = self.spec.as_dict(_numpy(obs), batched=True, what="replay observation")
        next_obs = self.spec.as_dict(_numpy(next_obs), batched=True, what="replay next observation")
        arrays = [
            torch.as_tensor(np.asarray(x), dtype=torch.float32, device=self.device)
            for x in (action, reward, done)
        ]
        n = arrays[0].shape[0]
        idx = (torch.arange(n, device=self.device) + self.ptr) % self.capacity
        for buf, x in zip((self.action, self.reward, self.done), arrays, strict=True):
            buf[idx] = x
        for stores, o in ((self.obs, obs), (self.next_obs, next_obs)):
            for name, buf in stores.items():
                buf[idx.to(buf.device)] = torch.as_tensor(
                    o[name], dtype=buf.dtype, device=buf.device
                )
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
            self._rows(self.obs, idx),
            self.action[idx],
            self.reward[idx],
            self._rows(self.next_obs, idx),
            self.done[idx],
        )

    def _rows(self, stores: dict[str, Tensor], idx: Tensor) -> ObsTensor:
        rows = {
            n: buf[idx.to(buf.device)].to(self.device, non_blocking=True)
            for n, buf in stores.items()
        }
        # the one-feature state spec samples one tensor, as before observation specs
        return rows[STATE] if self.spec.is_state else rows

    def _keys(self, which: str) -> dict[str, str]:
        """npz member per feature: ``obs`` / ``next_obs`` for the state spec (the files written
        before observation specs), ``obs.<feature>`` otherwise."""
        if self.spec.is_state:
            return {STATE: which}
        return {n: f"{which}.{n}" for n in self.spec}

    # io ---------------------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """The filled part as an ``.npz`` (written aside, then renamed into place)."""
        from pss.utils.common import save_npz

        n = self.size
        members = {
            key: stores[name][:n].cpu().numpy()
            for which, stores in (("obs", self.obs), ("next_obs", self.next_obs))
            for name, key in self._keys(which).items()
        }
        save_npz(
            path,
            **members,
            action=self.action[:n].cpu().numpy(),
            reward=self.reward[:n].cpu().numpy(),
            done=self.done[:n].cpu().numpy(),
            ptr=self.ptr,
            size=n,
            capacity=self.capacity,
        )

    def load(self, path: str | Path) -> None:
        """Read a file :meth:`save` wrote (``allow_pickle=False``); a damaged file, or one of
        another buffer shape, is one :class:`PSSError` line."""
        from pss.utils.common import load_npz

        obs_keys = [
            (stores, name, key)
            for which, stores in (("obs", self.obs), ("next_obs", self.next_obs))
            for name, key in self._keys(which).items()
        ]
        keys = (*(k for _, _, k in obs_keys), "action", "reward", "done", "ptr", "size", "capacity")
        f = load_npz(path, "replay file", keys)
        try:
            n, ptr, cap = int(f["size"]), int(f["ptr"]), int(f["capacity"])
        except (TypeError, ValueError):
            raise PSSError(
                f"replay file '{path}' is damaged (its counters are not numbers)"
            ) from None
        shapes_ok = (
            cap == self.capacity
            and all(f[k].shape == (n, *stores[name].shape[1:]) for stores, name, k in obs_keys)
            and f["action"].shape == (n, self.action.shape[1])
            and f["reward"].shape == (n,)
            and f["done"].shape == (n,)
            and 0 <= ptr < max(cap, 1)
            and n <= cap
        )
        if not shapes_ok:
            raise PSSError(
                f"replay file '{path}' does not match this run's buffer (capacity "
                f"{self.capacity}, observation {self.spec.describe()}, action "
                f"{self.action.shape[1]})"
            )
        for name in ("action", "reward", "done"):
            getattr(self, name)[:n] = torch.as_tensor(f[name], device=self.device)
        for stores, name, k in obs_keys:
            buf = stores[name]
            buf[:n] = torch.as_tensor(f[k], dtype=buf.dtype, device=buf.device)
        self.ptr, self.size = ptr, n


def _numpy(obs):
    """Tensors (a dict of them or one) as numpy, for the spec's checks."""
    if isinstance(obs, Mapping):
        return {k: v.cpu().numpy() if isinstance(v, Tensor) else v for k, v in obs.items()}
    return obs.cpu().numpy() if isinstance(obs, Tensor) else obs
