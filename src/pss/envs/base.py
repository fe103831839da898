"""Task environments with one interface: normalized observations, normalized actions, sparse
success reward, ``info["is_success"]``, time-limit truncation, optional end on success.

``TaskEnv`` is the Gymnasium environment a policy sees. Subclasses provide the simulator part
(``_reset_raw``, ``_step_raw``). With a :class:`~pss.data.normalization.Normalization` the
observation is mapped to [-1, 1] and the action is read as normalized and mapped back to the
robot's units (DPPO's convention); without one both are raw (scripted experts use that).

``ChunkEnv`` executes an action chunk ``[H, A]``: up to H low-level steps, rewards summed, stopping
early on termination or truncation (paper Sec. III-A: one RL step = one generator query).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from pss.data.normalization import Normalization
from pss.errors import PSSError
from pss.observation import ObservationSpec
from pss.tasks import TaskSpec


def observation_space(spec: ObservationSpec) -> gym.spaces.Space:
    """The Gymnasium space of ``spec``: a Box for the flat state (as before specs), else a Dict
    of one Box per feature (Gymnasium sorts its keys; PSS orders features by the spec)."""

    def box(f) -> gym.spaces.Box:
        if f.dtype == "uint8":
            return gym.spaces.Box(0, 255, f.shape, np.uint8)
        return gym.spaces.Box(-np.inf, np.inf, f.shape, np.float32)

    if spec.is_state:
        return box(spec["state"])
    return gym.spaces.Dict({n: box(f) for n, f in spec.items()})


class TaskEnv(gym.Env):
    """Base class. ``reset(seed=...)`` reproduces an episode exactly."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        spec: TaskSpec,
        normalization: Normalization | None = None,
        end_on_success: bool = True,
        horizon: int | None = None,
        camera: str | None = None,
        image_size: int = 64,
    ) -> None:
        super().__init__()
        self.task = spec
        if camera is not None and (
            isinstance(image_size, bool)
            or not isinstance(image_size, int | np.integer)
            or image_size < 8
        ):
            raise PSSError(f"field 'image_size' must be an integer >= 8, got {image_size!r}")
        self.camera, self.image_size = camera, int(image_size)
        if normalization is not None:
            if (normalization.obs_dim, normalization.action_dim) != (spec.obs_dim, spec.action_dim):
                raise PSSError(
                    f"normalization is for obs/action dims {normalization.obs_dim}/{normalization.action_dim} "
                    f"but task '{spec.name}' has {spec.obs_dim}/{spec.action_dim}"
                )
            normalization.check_action_range(f"normalization for task '{spec.name}'")
        self.normalization = normalization
        self.end_on_success = end_on_success
        self.horizon = int(horizon or spec.horizon)
        self._vector_spec = spec.observation_spec
        self.observation_spec = self._vector_spec
        if camera is not None:
            if type(self)._render_frame is TaskEnv._render_frame:
                raise PSSError(f"field 'camera': task '{spec.name}' has no camera rendering yet")
            from pss.envs.rendering import default_backend

            default_backend()
            # the frame beside the task's features: what a visual policy sees
            self.observation_spec = self._vector_spec.with_camera(camera, self.image_size)
        self.observation_space = observation_space(self.observation_spec)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (spec.action_dim,), np.float32)
        self._t = 0
        self._success = False

    raw_action_bounds: tuple[Any, Any] = (-1.0, 1.0)
    """What the simulator accepts, in its own units (the built-in suites take [-1, 1])."""

    # simulator part -------------------------------------------------------------------------
    def _reset_raw(self, seed: int | None) -> np.ndarray:
        """Reset the simulator (reseeding it when ``seed`` is given); raw observation ``[obs_dim]``."""
        raise NotImplementedError

    def _step_raw(self, action: np.ndarray) -> tuple[np.ndarray, bool]:
        """Apply a raw action ``[action_dim]`` in the simulator's units; ``(raw_obs, success)``."""
        raise NotImplementedError

    def _render_frame(self) -> np.ndarray:
        """The camera's frame now, uint8 ``[image_size, image_size, 3]`` (suites that render)."""
        raise NotImplementedError

    def raw_state(self) -> dict[str, np.ndarray]:
        """Named simulator quantities (object pose, gripper, goal) for scripted controllers."""
        raise NotImplementedError

    def object_position(self) -> np.ndarray | None:
        """World position ``[3]`` (m) of the object the task manipulates, or None if the task
        has none (what a simulated operator watches to declare a failure)."""
        return None

    # gymnasium API -------------------------------------------------------------------------
    @property
    def elapsed_steps(self) -> int:
        return self._t

    def _obs(self, raw: np.ndarray) -> np.ndarray:
        raw = np.asarray(raw, dtype=np.float64)
        if self.normalization is not None:
            flat = self.normalization.normalize_obs(raw)
        else:
            flat = raw.astype(np.float32)
        if self.camera is None and self._vector_spec.is_state:
            return flat
        # the simulator's one vector, named: the task's features in its spec's order
        out = {"state": flat} if self._vector_spec.is_state else self._vector_spec.split(flat)
        if self.camera is not None:
            out[f"image.{self.camera}"] = self._render_frame()
        return out

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        raw = self._reset_raw(seed)
        self._t = 0
        self._success = False
        return self._obs(raw), {"is_success": False}

    def step(self, action):
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (self.task.action_dim,):
            raise PSSError(
                f"action for task '{self.task.name}' must have shape [{self.task.action_dim}], got {list(np.shape(action))}"
            )
        if not np.all(np.isfinite(a)):
            raise PSSError(f"action for task '{self.task.name}' contains NaN or inf")
        if self.normalization is not None:
            a = self.normalization.unnormalize_action(np.clip(a, -1.0, 1.0))
        raw, success = self._step_raw(np.clip(a, *self.raw_action_bounds))
        self._t += 1
        self._success = bool(success)
        terminated = self._success and self.end_on_success
        truncated = (not terminated) and self._t >= self.horizon
        return (
            self._obs(raw),
            float(self._success),
            terminated,
            truncated,
            {"is_success": self._success},
        )


class ChunkEnv(gym.Wrapper):
    """Executes an action chunk ``[H, A]`` per step: up to H low-level actions, summed reward.

    ``info`` reports ``steps`` (low-level actions executed, < H when the episode ended inside the
    chunk) and ``is_success`` (success at the last executed step, or at any step before it).
    """

    def __init__(self, env: gym.Env, horizon: int) -> None:
        super().__init__(env)
        a = env.action_space
        self.chunk_horizon = int(horizon)
        self.action_space = gym.spaces.Box(
            np.broadcast_to(a.low, (horizon, *a.shape)).copy(),
            np.broadcast_to(a.high, (horizon, *a.shape)).copy(),
            dtype=np.float32,
        )

    def step(self, chunk):
        chunk = np.asarray(chunk)
        if chunk.shape != self.action_space.shape:
            raise PSSError(
                f"action chunk must have shape {list(self.action_space.shape)}, got {list(chunk.shape)}"
            )
        total = 0.0
        success = False
        obs = None
        terminated = truncated = False
        info: dict[str, Any] = {}
        n = 0
        for a in chunk:
            obs, r, terminated, truncated, info = self.env.step(a)
            n += 1
            total += float(r)
            success = success or bool(info.get("is_success", False))
            if terminated or truncated:
                break
        info = dict(info)
        info["steps"] = n
        info["is_success"] = success
        return obs, total, terminated, truncated, info
