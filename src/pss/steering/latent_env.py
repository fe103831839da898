"""The frozen policy as an RL environment whose action is the latent (paper Sec. III-A/B).

``LatentVectorEnv`` wraps a vector env of :class:`~pss.envs.base.ChunkEnv` workers and a
:class:`~pss.steering.latent_map.LatentMap` (re-exported here): a frozen generator with either a :class:`SteeringBasis` (PSS: action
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
from pss.generators.base import bind_observation_spec
from pss.observation import with_batch_axis
from pss.steering.latent_map import LatentMap
from pss.utils.common import derive_seed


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
        w = self.latent(action, obs)  # a state-adaptive basis reads the observation
        return w, self.gen.decode(obs, w)  # it checks and converts obs, a dict or an array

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
        spec = getattr(env.unwrapped, "observation_spec", None)
        if spec is not None:  # a task with named features: the base reads them in its order
            bind_observation_spec(self.gen, spec, "the generator")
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
        obs = with_batch_axis(self._obs)
        w = self.latent(np.asarray(action, np.float32)[None], obs)
        chunk = self.gen.decode(obs, w)
        obs, r, term, trunc, info = self.env.step(chunk[0].cpu().numpy())
        self._obs = obs
        info: dict[str, Any] = dict(info, noise=w[0].cpu().numpy(), chunk=chunk[0].cpu().numpy())
        return obs, r, term, trunc, info
