"""Camera frames: low-level env steps/s of one in-process env with an offscreen camera at 64 and
84 px, beside the same env's state-only steps/s, in one run (random actions in the normalized
box, episode resets included; the ratio is camera over state-only).

    MUJOCO_GL=egl python benchmarks/render.py [--task fetch-pick-place] [--camera external_camera_0] [--steps 300]
"""

from __future__ import annotations

import argparse

from envs import single  # benchmarks/envs.py: the same loop, state-only or with a camera


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="fetch-pick-place")
    ap.add_argument("--camera", default="external_camera_0")
    ap.add_argument("--steps", type=int, default=300)
    a = ap.parse_args()
    state = single(a.task, a.steps)
    rows = [("state only", "-", state, 1.0)]
    for size in (64, 84):
        sps = single(a.task, a.steps, camera=a.camera, image_size=size)
        rows.append((f"camera {a.camera}", f"{size}x{size}", sps, sps / state))
    print(f"| {a.task}, one env, {a.steps} steps | image | steps/s | ratio to state only |")
    print("|---|---|---|---|")
    for what, size, sps, ratio in rows:
        print(f"| {what} | {size} | {sps:.0f} | {ratio:.2f} |")


if __name__ == "__main__":
    main()
