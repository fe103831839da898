"""Environment throughput: low-level env steps/s for one env in this process, and for 1, 2 and
4 subprocess workers (Gymnasium AsyncVectorEnv, same-step autoreset), per task. Random actions
in the normalized action box; episode resets included.

    python benchmarks/envs.py [--tasks fetch-pick-place robomimic-lift ...] [--steps 600]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from pss.envs import TASKS, make_env
from pss.envs.vector import make_vector_env


def single(task: str, steps: int, **env_kwargs) -> float:
    """Steps/s of one in-process env (``env_kwargs`` to ``make_env``: a camera, say)."""
    env = make_env(task, **env_kwargs)
    try:
        env.reset(seed=0)
        rng = np.random.default_rng(0)
        t = time.perf_counter()
        for _ in range(steps):
            _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, env.action_space.shape))
            if term or trunc:
                env.reset()
        return steps / (time.perf_counter() - t)
    finally:
        env.close()  # a renderer too: an unclosed EGL context prints errors at exit


def vector(task: str, n: int, steps: int) -> float:
    venv = (
        make_vector_env(task, n, asynchronous=True)
        if n > 1
        else make_vector_env(task, 1, asynchronous=False)
    )
    if n == 1:  # one subprocess worker: use AsyncVectorEnv explicitly
        venv.close()
        from gymnasium.vector import AsyncVectorEnv, AutoresetMode

        venv = AsyncVectorEnv(
            [lambda: make_env(task)], context="fork", autoreset_mode=AutoresetMode.SAME_STEP
        )
    venv.reset(seed=0)
    rng = np.random.default_rng(0)
    iters = max(1, steps // n)
    t = time.perf_counter()
    for _ in range(iters):
        venv.step(rng.uniform(-1, 1, venv.action_space.shape))
    sps = iters * n / (time.perf_counter() - t)
    venv.close()
    return sps


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--tasks", nargs="+", default=list(TASKS))
    ap.add_argument("--steps", type=int, default=600)
    args = ap.parse_args()
    print("| task | obs | act | horizon | 1 env (in-process) | 1 worker | 2 workers | 4 workers |")
    print("|---|---|---|---|---|---|---|---|")
    for task in args.tasks:
        spec = TASKS[task]
        row = [single(task, args.steps)] + [vector(task, n, args.steps) for n in (1, 2, 4)]
        print(
            f"| {task} | {spec.obs_dim} | {spec.action_dim} | {spec.horizon} | "
            + " | ".join(f"{x:.0f}" for x in row)
            + " |",
            flush=True,
        )


if __name__ == "__main__":
    main()
