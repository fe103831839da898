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

from collections.abc import Callable

import numpy as np
import torch
from torch import Tensor

FIRST_ROWS = 1024
"""Frames a store allocates at first; it doubles as they are written, up to its ``slots``."""


class FrameStore:
    """``slots`` frames of ``shape`` (``[H, W, C]`` uint8) in host memory.

    The ring's memory grows as frames are written (doubling, up to ``slots``) instead of being
    allocated whole: a replay sized for 1M transitions of a 64 px camera would be 15 GB of
    frames, while a 30k-step run writes under 0.5 GB of them. Until the ring wraps, serial ``s``
    lives in slot ``s``, so growing keeps every frame in its slot (it copies them into the
    larger block, so both blocks are held for a moment). ``afford(bytes)`` is asked for the new
    block's bytes before each growth and may refuse it (:class:`pss.errors.PSSError`)."""

    def __init__(
        self, slots: int, shape: tuple[int, ...], afford: Callable[[int], None] | None = None
    ) -> None:
        self.slots, self.shape = int(slots), tuple(shape)
        self.frame_bytes = int(np.prod(self.shape))
        self._afford = afford
        self.frames = torch.empty(0, *self.shape, dtype=torch.uint8)
        self._reserve(min(self.slots, FIRST_ROWS))
        self.count = 0
        """Serials issued so far; serial ``s`` is present while ``s >= count - slots``."""

    def reserve_for(self, m: int) -> None:
        """Room for the next ``m`` frames (asks ``afford`` first, changes nothing if refused)."""
        self._reserve(min(self.slots, self.count + m))

    def _reserve(self, rows: int) -> None:
        """Room for slots ``[0, rows)``: grow to at least ``rows`` (doubling, at most
        ``slots``), keeping the frames written so far."""
        have = len(self.frames)
        if rows <= have:
            return
        new = min(self.slots, max(rows, 2 * have))
        if self._afford is not None:  # the old block stays until the copy is made
            self._afford(new * self.frame_bytes)
        grown = torch.empty(new, *self.shape, dtype=torch.uint8)
        grown[:have] = self.frames  # unwritten slots are never read: present serials only
        self.frames = grown

    def restore(self, frames: np.ndarray, count: int) -> None:
        """Put back what :meth:`filled` slots a save wrote (``frames [min(count, slots), H, W,
        C]``) and the serial counter."""
        self._reserve(len(frames))
        self.frames[: len(frames)] = torch.as_tensor(frames)
        self.count = int(count)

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
            self.reserve_for(m)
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
