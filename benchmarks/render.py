"""Camera frames: low-level env steps/s of one in-process env with an offscreen camera at 64 and
84 px, beside the same env's state-only steps/s, in one run (random actions in the normalized
box, episode resets included; the ratio is camera over state-only).

    MUJOCO_GL=egl python benchmarks/render.py [--task fetch-pick-place] [--camera external_camera_0] [--steps 300]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from pss.envs import make_env


def steps_per_s(task: str, steps: int, camera: str | None, size: int) -> float:
    env = make_env(task, camera=camera, image_size=size) if camera else make_env(task)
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
        env.close()  # the renderer too: an unclosed EGL context prints errors at exit


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="fetch-pick-place")
    ap.add_argument("--camera", default="external_camera_0")
    ap.add_argument("--steps", type=int, default=300)
    a = ap.parse_args()
    state = steps_per_s(a.task, a.steps, None, 0)
    rows = [("state only", "-", state, 1.0)]
    for size in (64, 84):
        sps = steps_per_s(a.task, a.steps, a.camera, size)
        rows.append((f"camera {a.camera}", f"{size}x{size}", sps, sps / state))
    print(f"| {a.task}, one env, {a.steps} steps | image | steps/s | ratio to state only |")
    print("|---|---|---|---|")
    for what, size, sps, ratio in rows:
        print(f"| {what} | {size} | {sps:.0f} | {ratio:.2f} |")


if __name__ == "__main__":
    main()
