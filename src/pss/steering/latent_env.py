"""The frozen policy as an RL environment whose action is the latent (paper Sec. III-A/B).

``LatentVectorEnv`` wraps a vector env of :class:`~pss.envs.base.ChunkEnv` workers, a frozen
generator and either a :class:`SteeringBasis` (PSS: action ``z in [-b, b]^k``, complement
resampled) or nothing (full latent / DSRL: action ``w in [-b, b]^D``). Each vector step makes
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
    """``action [B, k or D] -> noise w [B, D]`` with a seeded stream for the complement.

    PSS (paper Eq. latent): ``w = V_k z + V_perp eps`` with ``eps ~ N(0, I_{D-k})`` drawn anew
    at every call, so for ``z ~ N(0, I_k)`` the noise ``w`` is exactly the prior ``N(0, I_D)``.
    Full latent (no basis): ``w`` is the action itself.
    """

    def __init__(self, gen: Generator, basis: SteeringBasis | None, seed: int = 0) -> None:
        self.gen, self.basis = gen, basis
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

    def __call__(self, action: torch.Tensor) -> torch.Tensor:
        if self.basis is None:
            return action
        b = action.shape[0]
        eps = torch.randn(
            b, self._vp.shape[0], generator=self.rng, device=action.device
        )  # fresh every decode
        return action @ self._vk + eps @ self._vp


class LatentVectorEnv(gym.vector.VectorWrapper):
    """Vector env with latent actions; see the module docstring."""

    def __init__(
        self,
        venv: gym.vector.VectorEnv,
        gen: Generator,
        basis: SteeringBasis | None,
        bound: float,
        seed: int = 0,
        latent: LatentMap | None = None,
    ) -> None:
        super().__init__(venv)
        if bound <= 0:
            raise PSSError(f"field 'bound' must be positive, got {bound}")
        self.gen, self.basis, self.bound = gen, basis, float(bound)
        # A learner passes its own map (it owns the complement's stream and checkpoints it).
        self.latent = latent if latent is not None else LatentMap(gen, basis, seed)
        k = self.latent.action_dim
        self.single_action_space = gym.spaces.Box(-self.bound, self.bound, (k,), np.float32)
        self.action_space = gym.spaces.Box(-self.bound, self.bound, (venv.num_envs, k), np.float32)
        self._obs: np.ndarray | None = None

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:  # a seeded reset also fixes the complement's stream
            self.latent.reseed(derive_seed(int(seed), "complement-reset"))
        self._obs = obs
        return obs, info

    def decode(self, obs: np.ndarray, action: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """``(w [B, D], chunk [B, H, A])`` for latent ``action [B, k]`` at ``obs``: one decode call."""
        a = torch.as_tensor(
            np.clip(action, -self.bound, self.bound), dtype=torch.float32, device=self.gen.device
        )
        w = self.latent(a)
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

    def __init__(
        self, env: gym.Env, gen: Generator, basis: SteeringBasis | None, bound: float, seed: int = 0
    ):
        super().__init__(env)
        self.gen, self.bound = gen, float(bound)
        self.latent = LatentMap(gen, basis, seed)
        self.action_space = gym.spaces.Box(
            -self.bound, self.bound, (self.latent.action_dim,), np.float32
        )
        self._obs: np.ndarray | None = None

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self.latent.reseed(derive_seed(int(seed), "complement-reset"))
        self._obs = obs
        return obs, info

    def step(self, action):
        a = torch.as_tensor(
            np.clip(np.asarray(action, np.float32), -self.bound, self.bound)[None],
            device=self.gen.device,
        )
        w = self.latent(a)
        chunk = self.gen.decode(
            torch.as_tensor(self._obs[None], dtype=torch.float32, device=self.gen.device), w
        )
        obs, r, term, trunc, info = self.env.step(chunk[0].cpu().numpy())
        self._obs = obs
        info: dict[str, Any] = dict(info, noise=w[0].cpu().numpy(), chunk=chunk[0].cpu().numpy())
        return obs, r, term, trunc, info
