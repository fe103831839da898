"""Time for the robot runtime comes from an injected clock, so a 141-episode session can be tested
in seconds (docs/design.md).

- :class:`RealClock` is the wall clock (``time.monotonic``).
- :class:`VirtualClock` advances only when told to: ``sleep(dt)`` moves it by ``dt`` at once.
  Computation that really runs (SAC updates, decodes) is charged to it by ``charge``, which
  advances it by the real seconds the computation took, so a virtual session's timing profile
  shows the learner's true cost.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol, runtime_checkable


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


def charge(clock: Clock, real_seconds: float) -> None:
    """Account ``real_seconds`` of real computation on ``clock`` (a no-op on the real clock,
    where that time has already passed)."""
    if clock.virtual:
        clock.sleep(real_seconds)
