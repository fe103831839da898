"""One stop per process, for a run that a sweep starts and stops by signal.

A stop signal (the sweep's forwarded Ctrl-C, its SIGTERM, the parent's death signal) raises
``KeyboardInterrupt`` once, so the run leaves by the same path as a Ctrl-C: env workers ended,
lock released, one interruption line. Two ways a bare ``raise`` in a handler can fail are
covered here:

- the interrupt is swallowed: the handler runs between any two bytecodes, so it may land in a
  ``__del__``, a weakref callback or a library's ``except BaseException``, where Python prints
  "Exception ignored" and goes on. :func:`check` (called by the training loop at every vector
  step) raises it again at the next safe point;
- the cleanup hangs (a worker that never answers): a watchdog ends the process, and the
  multiprocessing children it still has, ``grace_s`` seconds after the first signal, so a stopped
  sweep never leaves a run training on.

Later signals do not raise: a second ``KeyboardInterrupt`` would cut the first one's cleanup.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading
import time

_requested = threading.Event()
EXIT_CODE = 130  # what a shell reports for a process ended by SIGINT


def install(signals: tuple[int, ...], grace_s: float = 60.0) -> None:
    """Make each of ``signals`` request the stop (raise once, then only count)."""

    def stop(signum, frame):
        if _requested.is_set():
            return
        _requested.set()
        threading.Thread(
            target=_end_after, args=(grace_s, signum), name="pss-stop-watchdog", daemon=True
        ).start()
        raise KeyboardInterrupt

    for s in signals:
        signal.signal(s, stop)


def requested() -> bool:
    """A stop signal has arrived in this process."""
    return _requested.is_set()


def check() -> None:
    """Raise ``KeyboardInterrupt`` if a stop was requested (again, if the first was swallowed)."""
    if _requested.is_set():
        raise KeyboardInterrupt


def _end_after(grace_s: float, signum: int) -> None:
    time.sleep(grace_s)
    name = signal.Signals(signum).name
    print(
        f"pss: still running {grace_s:g} s after {name}; ending it and its workers now "
        "(the last checkpoint is the resume point)",
        file=sys.stderr,
        flush=True,
    )
    for child in multiprocessing.active_children():
        child.kill()
    os._exit(EXIT_CODE)
