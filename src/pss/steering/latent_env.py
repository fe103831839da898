"""The frozen policy as an RL environment whose action is the latent (paper Sec. III-A/B).

``LatentVectorEnv`` wraps a vector env of :class:`~pss.envs.base.ChunkEnv` workers and a
:class:`LatentMap`: a frozen generator with either a :class:`SteeringBasis` (PSS: action
``z in [-b, b]^k``, complement resampled) or none (full latent / DSRL: action ``w in [-b, b]^D``). Each vector step makes
**one** decode call for all workers, executes up to H low-level actions per worker, and reports
per worker in ``info``: ``steps`` (low-level actions executed), ``noise`` (w) and ``chunk``.

``LatentActionEnv`` is the same logic for one (non-vector) Gymnasium environment, for tools that
expect the single-env API (Stable-Baselines3, ``check_env``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch

from pss.envs.vector import episode_ends, info_field
from pss.errors import PSSError
from pss.generators.base import Generator
from pss.steering.basis import SteeringBasis
from pss.utils.common import derive_seed


class LatentMap:
    """``action [B, k or D] -> noise w [B, D]``: the one place the latent bound is applied.

    PSS (paper Eq. latent): ``w = V_k z + V_perp eps`` with ``eps ~ N(0, I_{D-k})`` drawn anew
    at every call from the map's seeded stream, so for ``z ~ N(0, I_k)`` the noise ``w`` is
    exactly the prior ``N(0, I_D)``. Full latent (no basis): ``w`` is the action itself.
    Actions are clipped to ``[-bound, bound]`` first (SAC's actor already stays inside; the
    warm-up's prior draws and any caller's actions may not).
    """

    def __init__(
        self, gen: Generator, basis: SteeringBasis | None, bound: float, seed: int = 0
    ) -> None:
        if not bound > 0:
            raise PSSError(f"field 'bound' must be a positive number, got {bound!r}")
        self.gen, self.basis, self.bound = gen, basis, float(bound)
        self.device = gen.device
        d = gen.noise_dim
        if basis is not None and basis.dim != d:
            raise PSSError(f"basis has D={basis.dim} but the generator's noise dimension is {d}")
        self.action_dim = basis.k if basis is not None else d
        self.rng = torch.Generator(device=gen.device).manual_seed(seed)
        if basis is not None:
            self._vk, self._vp = basis.torch_parts(gen.device)

    def reseed(self, seed: int) -> None:
        self.rng.manual_seed(seed)

    def fork(self, seed: int) -> LatentMap:
        """The same map (generator, basis, bound) with its own complement stream from ``seed``."""
        return LatentMap(self.gen, self.basis, self.bound, seed)

    def clip(self, action: np.ndarray) -> np.ndarray:
        """``action`` clipped to the latent box, as float32 (what the replay stores)."""
        return np.clip(np.asarray(action, np.float32), -self.bound, self.bound)

    def __call__(self, action: torch.Tensor | np.ndarray) -> torch.Tensor:
        a = torch.as_tensor(action, dtype=torch.float32, device=self.device)
        a = a.clamp(-self.bound, self.bound)
        if self.basis is None:
            return a
        eps = torch.randn(
            a.shape[0], self._vp.shape[0], generator=self.rng, device=self.device
        )  # fresh every decode
        return a @ self._vk + eps @ self._vp


class LatentVectorEnv(gym.vector.VectorWrapper):
    """Vector env with latent actions; see the module docstring."""

    def __init__(self, venv: gym.vector.VectorEnv, latent: LatentMap) -> None:
        super().__init__(venv)
        # a learner passes its own map: it owns the complement's stream and checkpoints it
        self.latent, self.gen, self.basis = latent, latent.gen, latent.basis
        k, b = latent.action_dim, latent.bound
        self.single_action_space = gym.spaces.Box(-b, b, (k,), np.float32)
        self.action_space = gym.spaces.Box(-b, b, (venv.num_envs, k), np.float32)
        self._obs: np.ndarray | None = None

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:  # a seeded reset also fixes the complement's stream
            self.latent.reseed(derive_seed(int(seed), "complement-reset"))
        self._obs = obs
        return obs, info

    def decode(self, obs: np.ndarray, action: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """``(w [B, D], chunk [B, H, A])`` for latent ``action [B, k]`` at ``obs``: one decode call."""
        w = self.latent(action)
        return w, self.gen.decode(
            torch.as_tensor(obs, dtype=torch.float32, device=self.gen.device), w
        )

    def step(self, action):
        if self._obs is None:
            raise PSSError("call reset() before step()")
        action = np.asarray(action, dtype=np.float32)
        if action.shape != self.action_space.shape:
            raise PSSError(
                f"latent action must have shape {list(self.action_space.shape)}, got {list(action.shape)}"
            )
        w, chunk = self.decode(self._obs, action)
        chunk_np = chunk.cpu().numpy()
        obs, reward, term, trunc, info = self.env.step(chunk_np)
        ended = episode_ends(term, trunc)
        info = dict(info)
        info["steps"] = info_field(info, "steps", ended, 0).astype(np.int64)
        info["is_success"] = info_field(info, "is_success", ended, False).astype(bool)
        info["noise"] = w.cpu().numpy()
        info["chunk"] = chunk_np
        self._obs = obs
        return obs, reward, term, trunc, info


class LatentActionEnv(gym.Wrapper):
    """Single-env version: a :class:`~pss.envs.base.ChunkEnv` driven through the latent."""

    def __init__(self, env: gym.Env, latent: LatentMap) -> None:
        super().__init__(env)
        self.latent, self.gen = latent, latent.gen
        b = latent.bound
        self.action_space = gym.spaces.Box(-b, b, (latent.action_dim,), np.float32)
        self._obs: np.ndarray | None = None

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self.latent.reseed(derive_seed(int(seed), "complement-reset"))
        self._obs = obs
        return obs, info

    def step(self, action):
        w = self.latent(np.asarray(action, np.float32)[None])
        chunk = self.gen.decode(
            torch.as_tensor(self._obs[None], dtype=torch.float32, device=self.gen.device), w
        )
        obs, r, term, trunc, info = self.env.step(chunk[0].cpu().numpy())
        self._obs = obs
        info: dict[str, Any] = dict(info, noise=w[0].cpu().numpy(), chunk=chunk[0].cpu().numpy())
        return obs, r, term, trunc, info
