"""Camera frames: low-level env steps/s of one in-process env with an offscreen camera at 64 and
84 px, beside the same env's state-only steps/s, in one run, per task (random actions in the
normalized box, episode resets included; the ratio is camera over state-only). Each task's
camera: Fetch's external_camera_0, RoboMimic's agentview (--camera overrides both).

    MUJOCO_GL=egl python benchmarks/render.py [--tasks fetch-pick-place robomimic-can] [--camera NAME] [--steps 300]
"""

from __future__ import annotations

import argparse

from envs import single  # benchmarks/envs.py: the same loop, state-only or with a camera

CAMERAS = {"fetch": "external_camera_0", "robomimic": "agentview"}
"""The default camera of each suite (the task name's prefix)."""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="+", default=["fetch-pick-place", "robomimic-can"])
    ap.add_argument("--camera", default=None, help="one camera for every task")
    ap.add_argument("--steps", type=int, default=300)
    a = ap.parse_args()
    print(f"| task, one env, {a.steps} steps | camera | image | steps/s | ratio to state only |")
    print("|---|---|---|---|---|")
    for task in a.tasks:
        camera = a.camera or CAMERAS[task.split("-")[0]]
        state = single(task, a.steps)
        print(f"| {task} | state only | - | {state:.0f} | 1.00 |", flush=True)
        for size in (64, 84):
            sps = single(task, a.steps, camera=camera, image_size=size)
            print(
                f"| {task} | {camera} | {size}x{size} | {sps:.0f} | {sps / state:.2f} |", flush=True
            )


if __name__ == "__main__":
    main()
