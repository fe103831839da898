"""Evaluation of a chunk policy over a fixed number of episodes (SPEC section 5).

Episodes are split evenly over the vector workers before the run starts (worker ``i`` runs its
quota and its later results are ignored), so the estimate is not biased towards short episodes,
as "stop at the first N finished episodes" would be when successes end episodes early.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from pss.data.normalization import Normalization
from pss.envs.vector import episode_ends, info_field, make_vector_env
from pss.experiments.metrics import wilson_interval
from pss.utils.common import progress_bar

ChunkPolicy = Callable[[np.ndarray], np.ndarray]
"""``obs [n_envs, obs_dim] (normalized) -> chunk [n_envs, H, A] (normalized)``."""


@dataclass(frozen=True)
class EvalResult:
    task: str
    episodes: int
    successes: int
    success_rate: float
    ci_low: float
    ci_high: float
    mean_length: float
    """Mean episode length in low-level steps."""
    env_steps: int
    wall_s: float
    env_steps_per_s: float
    seed: int
    n_envs: int

    def to_dict(self) -> dict:
        return asdict(self)


def evaluate(
    task: str,
    policy: ChunkPolicy,
    horizon: int,
    normalization: Normalization,
    episodes: int = 200,
    n_envs: int = 4,
    seed: int = 0,
    end_on_success: bool = True,
    progress: bool = True,
    venv=None,
    on_episode: Callable[[int, int, int], None] | None = None,
) -> EvalResult:
    """Run ``episodes`` episodes of ``policy`` on ``task``; success rate with a Wilson 95 % CI.

    ``venv`` may be an existing vector env of :class:`~pss.envs.base.ChunkEnv` (it is reset, not
    closed); otherwise one is made and closed here. ``on_episode(done, total, successes)`` is
    called after every counted episode (the training bar shows evaluation progress with it).
    """
    own = venv is None
    n_envs = max(1, min(n_envs, episodes))
    if own:
        venv = make_vector_env(
            task, n_envs, normalization, chunk_horizon=horizon, end_on_success=end_on_success
        )
    n_envs = venv.num_envs
    quota = np.full(n_envs, episodes // n_envs)
    quota[: episodes % n_envs] += 1
    done = np.zeros(n_envs, int)
    succ = 0
    lengths: list[int] = []
    ep_len = np.zeros(n_envs, int)
    t0 = time.time()
    obs, _ = venv.reset(seed=seed)
    bar = progress_bar(total=episodes, desc=f"eval {task}", unit="ep", disable=not progress)
    try:
        while (done < quota).any():
            chunk = policy(obs)
            obs, _, term, trunc, info = venv.step(chunk)
            ended = episode_ends(term, trunc)
            steps = info_field(info, "steps", ended, 0)
            success = info_field(info, "is_success", ended, False)
            active = done < quota
            ep_len += np.where(active, steps, 0)
            for i in np.flatnonzero(ended & active):
                succ += int(bool(success[i]))
                lengths.append(int(ep_len[i]))
                done[i] += 1
                bar.set_postfix(success=f"{succ / len(lengths):.2f}")
                bar.update(1)
                if on_episode is not None:
                    on_episode(len(lengths), episodes, succ)
            ep_len[ended] = 0
    finally:
        bar.close()
        if own:
            venv.close()
    wall = time.time() - t0
    lo, hi = wilson_interval(succ, episodes)
    total = int(sum(lengths))
    return EvalResult(
        task,
        episodes,
        succ,
        succ / episodes,
        lo,
        hi,
        float(np.mean(lengths)),
        total,
        wall,
        total / max(wall, 1e-9),
        seed,
        n_envs,
    )


def generator_policy(gen, seed: int = 0) -> ChunkPolicy:
    """The frozen base with prior noise ``w ~ N(0, I)`` (its own seeded stream)."""
    import torch

    g = torch.Generator(device=gen.device).manual_seed(seed)

    def act(obs: np.ndarray) -> np.ndarray:
        return gen.sample(np.asarray(obs, np.float32), generator=g).cpu().numpy()

    return act
