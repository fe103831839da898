"""Evaluation of a chunk policy over a fixed number of episodes (docs/protocol.md).

Episodes are split evenly over the vector workers before the run starts (worker ``i`` runs its
quota and its later results are ignored), so the estimate is not biased towards short episodes,
as "stop at the first N finished episodes" would be when successes end episodes early.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tyro

from pss.data.normalization import Normalization
from pss.envs.vector import episode_ends, info_field, make_vector_env, workers_closed
from pss.errors import PSSError
from pss.utils import stopping
from pss.utils.common import progress_bar
from pss.utils.fields import ranged
from pss.utils.stats import wilson_interval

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
    on_step: Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], None]
    | None = None,
    env_options: dict | None = None,
) -> EvalResult:
    """Run ``episodes`` episodes of ``policy`` on ``task``; success rate with a Wilson 95 % CI.

    ``venv`` may be an existing vector env of :class:`~pss.envs.base.ChunkEnv` (it is reset, not
    closed); otherwise one is made (with ``env_options``: a camera) and closed here. ``on_episode(done, total, successes)`` is
    called after every counted episode (the training bar shows evaluation progress with it).
    ``on_step(rewards [n], steps [n], ended [n], success [n], counted [n])`` is called after every
    vector step with each worker's summed chunk reward, its executed low-level steps, whether its
    episode ended (and succeeded), and whether that worker's episode counts (it is within its
    quota): what a diagnostic
    that follows the policy's queries (:class:`pss.learning.diagnostics.ValueCheck`) needs.
    """
    if episodes < 1:
        raise PSSError(f"field 'episodes' must be an integer >= 1, got {episodes}")
    if n_envs < 1:
        raise PSSError(f"field 'n_envs' must be an integer >= 1, got {n_envs}")
    own = venv is None
    n_envs = max(1, min(n_envs, episodes))
    if own:
        venv = make_vector_env(
            task,
            n_envs,
            normalization,
            chunk_horizon=horizon,
            end_on_success=end_on_success,
            **(env_options or {}),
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
    with workers_closed(lambda: [venv] if own else []):
        try:
            while (done < quota).any():
                stopping.check()  # a stop signal swallowed where it landed is raised here
                chunk = policy(obs)
                obs, rewards, term, trunc, info = venv.step(chunk)
                ended = episode_ends(term, trunc)
                steps = info_field(info, "steps", ended, 0)
                success = info_field(info, "is_success", ended, False)
                active = done < quota
                if on_step is not None:
                    on_step(np.asarray(rewards), np.asarray(steps), ended, success, active)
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
        return gen.sample(obs, generator=g).cpu().numpy()

    return act


def evaluate_base(
    task: str | None,
    checkpoint: Path | None = None,
    family: str = "diffusion",
    normalization: Path | None = None,
    episodes: int = 200,
    n_envs: int = 4,
    seed: int = 0,
    end_on_success: bool = True,
    device: str = "cpu",
    progress: bool = True,
) -> dict[str, Any]:
    """Evaluate a frozen base with prior noise (``checkpoint``, or the built-in base of
    ``task`` and ``family``); the result with the base's provenance."""
    from pss.generators.base import camera_options
    from pss.generators.bases import load_frozen_base
    from pss.utils.common import resolve_device

    gen, ck, name = load_frozen_base(
        task, checkpoint, family, normalization, resolve_device(device)
    )
    res = evaluate(
        name,
        generator_policy(gen, seed),
        gen.horizon,
        gen.normalization,
        episodes=episodes,
        n_envs=n_envs,
        seed=seed,
        end_on_success=end_on_success,
        progress=progress,
        env_options=camera_options(gen),  # a visual base's camera
    ).to_dict()
    res.update(
        checkpoint=str(ck),
        family=gen.family,
        checkpoint_hash=gen.metadata.get("checkpoint_hash"),
        data=gen.metadata.get("dataset"),
    )
    return res


def evaluate_run(
    run_dir: Path,
    episodes: int = 200,
    n_envs: int = 4,
    seed: int = 0,
    best: bool = False,
    device: str = "cpu",
    progress: bool = True,
) -> dict[str, Any]:
    """Evaluate a run's latest (or best) actor with the stochastic policy."""
    from pss.generators.base import camera_options
    from pss.learning.build import load_actor
    from pss.learning.policy import SteeringPolicy
    from pss.utils.common import derive_seed, resolve_device

    ta = load_actor(Path(run_dir), resolve_device(device), best=best)
    try:
        res = evaluate(
            ta.cfg.task,
            SteeringPolicy.seeded(ta.actor, ta.latent, derive_seed(seed, "eval-run-policy")),
            ta.gen.horizon,
            ta.gen.normalization,
            episodes,
            n_envs,
            seed,
            True,
            progress,
            # the run's camera (a pixel actor), the base's (a visual base)
            env_options=camera_options(ta.gen, ta.cfg.env_options()),
        ).to_dict()
    finally:
        ta.gen.close()  # a served base's connection
    res.update(
        run=str(run_dir),
        actor=str(ta.path),
        actor_env_steps=ta.env_steps,
        mode=ta.cfg.mode,
        family=ta.gen.family,
    )
    return res


@dataclass
class EvalArgs:
    """Evaluate a frozen base with prior noise (--checkpoint, or the built-in base of --task),
    or a training run's actor (RUN_DIR): success rate, Wilson 95% interval, mean length, steps/s."""

    run_dir: tyro.conf.Positional[Path | None] = None
    """A training run folder (pss train); omit to evaluate a frozen base."""
    checkpoint: Path | None = None
    """Generator checkpoint (PSS or DPPO format); default: the built-in base of --task."""
    task: str | None = None
    """Task to evaluate on (default: the task recorded in the checkpoint or run)."""
    family: str = "diffusion"
    """Built-in base family when --checkpoint is omitted (diffusion or flow)."""
    episodes: ranged(int, ge=1) = 200
    n_envs: ranged(int, ge=1) = 4
    """Parallel environment workers."""
    seed: int = 0
    best: bool = False
    """RUN_DIR only: evaluate the best checkpoint instead of the latest."""
    end_on_success: bool = True
    """End an episode at its first success (False keeps DPPO's never-ending episodes)."""
    normalization: Path | None = None
    """DPPO checkpoints: normalization.npz (default: the file next to the checkpoint)."""
    device: str = "cpu"
    json: bool = False
    """Print the result as JSON."""
    progress: bool = True


def run_eval_command(args: EvalArgs) -> None:
    """``pss eval``: a frozen base (``--task``/``--checkpoint``) or a run's actor (RUN_DIR)."""
    from pss.utils.common import dumps

    if args.run_dir is not None:
        res = evaluate_run(
            args.run_dir,
            episodes=args.episodes,
            n_envs=args.n_envs,
            seed=args.seed,
            best=args.best,
            device=args.device,
            progress=args.progress,
        )
    else:
        res = evaluate_base(
            args.task,
            args.checkpoint,
            args.family,
            args.normalization,
            episodes=args.episodes,
            n_envs=args.n_envs,
            seed=args.seed,
            end_on_success=args.end_on_success,
            device=args.device,
            progress=args.progress,
        )
    if args.json:
        print(dumps(res))
        return
    print(
        f"{res['task']}: success {res['success_rate']:.3f} [{res['ci_low']:.3f}, {res['ci_high']:.3f}] "
        f"over {res['episodes']} episodes, mean length {res['mean_length']:.1f}, "
        f"{res['env_steps_per_s']:.0f} env steps/s"
    )
