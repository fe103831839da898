"""Vectorized task environments in subprocess workers (Gymnasium's vector API).

Autoreset is Gymnasium's ``SAME_STEP`` mode: when a worker's episode ends, ``step`` returns the
*first observation of the next episode* in ``obs`` and puts the ending episode's last observation
and info in ``info["final_obs"]`` / ``info["final_info"]`` (masks ``info["_final_obs"]``), so a
learner can store the true ``s'`` and read the episode's success. :func:`final_observations`
and :func:`episode_ends` unpack them.

Seeding: ``reset(seed=s)`` seeds worker ``i`` with ``s + i``; later episodes continue each
worker's own random stream, so a run is reproducible for a given seed and worker count.
"""

from __future__ import annotations

import contextlib
import functools
import os
import signal
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

from pss.data.normalization import Normalization
from pss.envs.base import ChunkEnv
from pss.envs.registry import make_env, task_spec


def _make(task: str, normalization: dict | None, chunk: int | None, env_kwargs: dict) -> gym.Env:
    norm = Normalization.from_dict(normalization) if normalization is not None else None
    env: gym.Env = make_env(task, normalization=norm, **env_kwargs)
    if chunk:
        env = ChunkEnv(env, chunk)
    return env


def _make_in_worker(parent_pid: int, *args: Any) -> gym.Env:
    """``_make`` for a subprocess worker, which also gives the worker the signals a worker
    should have: the run owns its workers' lifetime, so a Ctrl-C (SIGINT, sent to the whole
    process group) is left to the run, which closes them, and SIGTERM (the run's
    ``close(terminate=True)``) ends a worker at once instead of running a handler inherited
    from the run by ``fork``. Gymnasium also calls this once in the run itself (to read the
    spaces), where the signals are left alone."""
    if os.getpid() != parent_pid:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    return _make(*args)


def make_vector_env(
    task: str,
    n_envs: int,
    normalization: Normalization | None = None,
    chunk_horizon: int | None = None,
    asynchronous: bool = True,
    context: str | None = "fork",
    **env_kwargs: Any,
) -> gym.vector.VectorEnv:
    """``n_envs`` copies of ``task`` (each a :class:`ChunkEnv` when ``chunk_horizon`` is set).

    ``asynchronous`` runs them in subprocesses (forked: workers only step simulators, never
    torch, and fork works without a ``__main__`` guard; camera workers are spawned, see
    below); otherwise in this process.
    """
    task_spec(task)  # unknown names fail here, in the parent, with the list of known ones
    fn = functools.partial(
        _make,
        task,
        normalization.to_dict() if normalization is not None else None,
        chunk_horizon,
        env_kwargs,
    )
    if asynchronous and n_envs > 1:
        if env_kwargs.get("camera") is not None and context == "fork":
            # a forked worker that opens an EGL context hangs under Mesa once its parent has
            # ever opened one (a test suite, an in-process env, a notebook): camera workers
            # start fresh interpreters (the calling script needs a __main__ guard; pss's
            # commands and pytest have one)
            context = "spawn"
        worker_fn = functools.partial(_make_in_worker, os.getpid(), *fn.args)
        return AsyncVectorEnv(
            [worker_fn] * n_envs, context=context, autoreset_mode=AutoresetMode.SAME_STEP
        )
    return SyncVectorEnv([fn] * n_envs, autoreset_mode=AutoresetMode.SAME_STEP)


@contextlib.contextmanager
def workers_closed(venvs: Callable[[], Iterable[gym.vector.VectorEnv]]) -> Iterator[None]:
    """Close the vector envs ``venvs()`` names (called at exit, so envs started inside the block
    count) when the block ends. Leaving by an exception (Ctrl-C, a sweep's SIGTERM, a fault), a
    worker may still be mid-step: its workers are ended at once (``terminate``) instead of
    awaited, or left to ``__del__`` at interpreter shutdown, which prints a traceback. The
    caller's last checkpoint is the resume point."""
    failed = True
    try:
        yield
        failed = False
    finally:
        import warnings

        with warnings.catch_warnings():
            # ending workers mid-step is what this does on purpose: gymnasium's note on it is noise
            warnings.filterwarnings("ignore", message=".*while waiting for a pending call")
            for v in venvs():
                v.close(terminate=failed)


def episode_ends(terminated: np.ndarray, truncated: np.ndarray) -> np.ndarray:
    """``[n_envs]`` bool: the worker's episode ended at this step."""
    return np.logical_or(terminated, truncated)


def final_observations(obs: np.ndarray, info: dict, ended: np.ndarray) -> np.ndarray:
    """``s'`` per worker: the ending episode's last observation where ``ended``, else ``obs``
    (an array, or a dict of arrays for a task with named features)."""
    if isinstance(obs, dict):
        nxt_d = {k: np.array(v, copy=True) for k, v in obs.items()}
        if ended.any():
            mask = info.get("_final_obs", ended)
            for i in np.flatnonzero(mask):
                for k in nxt_d:
                    nxt_d[k][i] = info["final_obs"][i][k]
        return nxt_d
    nxt = np.array(obs, copy=True)
    if ended.any():
        mask = info.get("_final_obs", ended)
        for i in np.flatnonzero(mask):
            nxt[i] = info["final_obs"][i]
    return nxt


def info_field(info: dict, key: str, ended: np.ndarray, default: Any = 0) -> np.ndarray:
    """Per-worker ``key`` of this step's info, taken from ``final_info`` for ending workers."""
    n = len(ended)
    out = np.array(info.get(key, np.full(n, default)), copy=True)
    if ended.any() and "final_info" in info:
        fin = info["final_info"]
        vals = fin.get(key)
        mask = fin.get(f"_{key}", ended)
        if vals is not None:
            for i in np.flatnonzero(np.logical_and(mask, ended)):
                out[i] = vals[i]
    return out
