"""Time for the robot runtime comes from an injected clock, so a 141-episode session can be tested
in seconds (docs/design.md).

- :class:`RealClock` is the wall clock (``time.monotonic``).
- :class:`VirtualClock` advances only when told to: ``sleep(dt)`` moves it by ``dt`` at once.
  What computation costs on it comes from stated models, never from how long it really took:
  a query's latency from the simulated latency model, an SAC update from
  :data:`DEFAULT_UPDATE_COST_S` per gradient step (``--update-cost-s``), so a virtual session
  is a pure function of its seed on any machine. The measured durations are recorded apart.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol, runtime_checkable

DEFAULT_UPDATE_COST_S = 0.064
"""The virtual clock's charge per SAC gradient step: the rate measured on this project's 2-core
CPU for the Fetch preset's 256x3 networks at batch 256 during a session (4,850 updates in
309 s in the 400-episode session of revision 3421152, its docs/robot/timing.json)."""


@runtime_checkable
class Clock(Protocol):
    virtual: bool

    def now(self) -> float:
        """Seconds since an arbitrary origin."""
        ...

    def sleep(self, seconds: float) -> None:
        """Let ``seconds`` pass."""
        ...


class RealClock:
    virtual = False

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class VirtualClock:
    """A clock that jumps; thread-safe (the learner thread and the control loop share it)."""

    virtual = True

    def __init__(self, start: float = 0.0) -> None:
        self._t = float(start)
        self._lock = threading.Lock()

    def now(self) -> float:
        with self._lock:
            return self._t

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            with self._lock:
                self._t += float(seconds)

    def advance_to(self, t: float) -> None:
        with self._lock:
            self._t = max(self._t, float(t))

    def state(self) -> dict[str, float]:
        """What a session checkpoint keeps: the time, so a resumed session continues it."""
        return {"t": self.now()}

    def load_state(self, st: dict[str, float]) -> None:
        with self._lock:
            self._t = float(st["t"])
