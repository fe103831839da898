"""Offscreen camera frames from MuJoCo (issue: visual policies; docs/tasks.md, "Cameras").

MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` when it is first imported; an env built with
a camera sets it to ``egl`` (Mesa renders offscreen on a CPU-only machine) when nothing chose one,
no display is present and MuJoCo is not imported yet (state-only runs never touch it). A renderer that cannot start is one line naming ``MUJOCO_GL`` and the two
offscreen backends (at the first frame, when the context opens). Every renderer is closed explicitly (an unclosed EGL context prints errors
when the interpreter exits).
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from pss.errors import PSSError

IMAGE_PREFIX = "image."
"""Camera features are named ``image.<camera>`` (uint8 ``[size, size, 3]``)."""


def default_backend() -> None:
    """``MUJOCO_GL=egl`` where nothing chose a backend, no display is there and MuJoCo is not
    imported yet (it reads the variable once)."""
    import sys

    if (
        "MUJOCO_GL" not in os.environ
        and not os.environ.get("DISPLAY")
        and "mujoco" not in sys.modules
    ):
        os.environ["MUJOCO_GL"] = "egl"


def camera_names(model: Any) -> list[str]:
    import mujoco

    return [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]


class CameraRenderer:
    """``frame(data) -> uint8 [size, size, 3]`` from one named camera of ``model``."""

    def __init__(
        self,
        model: Any,
        camera: str,
        size: int,
        task: str,
        hidden_geom_groups: tuple[int, ...] = (),
    ) -> None:
        """``hidden_geom_groups``: MuJoCo geom groups not drawn (robosuite hides group 0, its
        collision meshes, from its cameras)."""
        names = camera_names(model)
        if camera not in names:
            raise PSSError(
                f"field 'camera': task '{task}' has no camera '{camera}'; its cameras: "
                f"{', '.join(names)}"
            )
        if isinstance(size, bool) or not isinstance(size, int | np.integer) or size < 8:
            raise PSSError(f"field 'image_size' must be an integer >= 8, got {size!r}")
        most = min(int(model.vis.global_.offwidth), int(model.vis.global_.offheight))
        if size > most:
            raise PSSError(
                f"field 'image_size' must be at most {most} (the model's offscreen buffer), "
                f"got {size}"
            )
        import mujoco

        self._model, self._renderer = model, None
        self.camera, self.size = camera, int(size)
        self._option = mujoco.MjvOption()
        for g in hidden_geom_groups:
            self._option.geomgroup[g] = 0

    def _start(self):
        """The GL context, opened at the first frame: an env made only to read its spaces
        (Gymnasium's AsyncVectorEnv makes one in the parent before it forks its workers) opens
        none, and a forked worker never inherits a live EGL context, where Mesa hangs."""
        import mujoco

        try:
            self._renderer = mujoco.Renderer(self._model, self.size, self.size)
        except Exception as e:  # noqa: BLE001 - GL backends fail in many ways
            backend = os.environ.get("MUJOCO_GL", "(unset: glfw)")
            raise PSSError(
                f"offscreen rendering failed with MUJOCO_GL={backend} ({type(e).__name__}: "
                f"{str(e).splitlines()[0] if str(e) else ''}); start with MUJOCO_GL=egl (Mesa "
                "libEGL) or MUJOCO_GL=osmesa (libOSMesa)"
            ) from None
        return self._renderer

    def frame(self, data: Any) -> np.ndarray:
        r = self._renderer or self._start()
        r.update_scene(data, camera=self.camera, scene_option=self._option)
        return np.array(r.render(), dtype=np.uint8, copy=True)

    def close(self) -> None:
        r, self._renderer = getattr(self, "_renderer", None), None
        if r is not None:
            r.close()
