"""A ring of uint8 camera frames, each stored once, addressed by a serial number.

A replay of image observations holds two frames per transition, ``obs`` and ``next_obs``, but
along an episode the next observation of one transition *is* the observation of the next: the
memory-efficient DrQ-v2 buffers (``drqv2/replay_buffer.py``) store each frame once and index
into it. Here a frame gets a serial number when it is written (0, 1, 2, ...) and lives in slot
``serial % slots`` until ``slots`` later frames have been written over it; the replay keeps
serials per transition and drops the transitions whose frames are about to be overwritten
(:meth:`pss.rl.replay.ReplayBuffer.add`).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor


class FrameStore:
    """``slots`` frames of ``shape`` (``[H, W, C]`` uint8) in host memory."""

    def __init__(self, slots: int, shape: tuple[int, ...]) -> None:
        self.slots, self.shape = int(slots), tuple(shape)
        self.frames = torch.zeros(self.slots, *self.shape, dtype=torch.uint8)
        self.count = 0
        """Serials issued so far; serial ``s`` is present while ``s >= count - slots``."""

    @property
    def first_present(self) -> int:
        """The oldest serial whose frame has not been overwritten."""
        return max(0, self.count - self.slots)

    @property
    def filled(self) -> int:
        """Slots written at least once (what a save writes)."""
        return min(self.count, self.slots)

    def write(self, frames: np.ndarray) -> np.ndarray:
        """Append ``frames [m, H, W, C]``; returns their serials ``int64 [m]``."""
        m = len(frames)
        serials = np.arange(self.count, self.count + m, dtype=np.int64)
        if m:
            self.frames[torch.as_tensor(serials % self.slots)] = torch.as_tensor(frames)
        self.count += m
        return serials

    def read(self, serials: Tensor | np.ndarray) -> Tensor:
        """The frames of ``serials [...]`` as ``uint8 [..., H, W, C]`` (host memory)."""
        return self.frames[torch.as_tensor(serials) % self.slots]

    def equal_rows(self, serials: np.ndarray, frames: np.ndarray) -> np.ndarray:
        """``bool [m]``: row ``i`` of ``frames`` is byte-equal to the stored frame ``serials[i]``
        (and that frame is still present)."""
        present = serials >= self.first_present
        out = np.zeros(len(serials), dtype=bool)
        if present.any():
            stored = self.read(serials[present]).numpy()
            out[present] = (stored == frames[present]).reshape(int(present.sum()), -1).all(1)
        return out
