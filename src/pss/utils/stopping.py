"""One stop per process, for a run that a sweep starts and stops by signal.

A stop signal (the sweep's forwarded Ctrl-C, its SIGTERM, the parent's death signal) raises
``KeyboardInterrupt`` once, so the run leaves by the same path as a Ctrl-C: env workers ended,
lock released, one interruption line. Two ways a bare ``raise`` in a handler can fail are
covered here:

- the interrupt is swallowed: the handler runs between any two bytecodes, so it may land in a
  ``__del__``, a weakref callback or a library's ``except BaseException``, where Python goes on
  (a one-line note replaces its "Exception ignored" traceback). :func:`check` (called by the
  training loop at every vector step and by evaluation at every chunk) raises it again;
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
_signal_name = "a stop signal"  # the first stop signal's name, for the watchdog's line
EXIT_CODE = 130  # what a shell reports for a process ended by SIGINT


def install(signals: tuple[int, ...], grace_s: float = 60.0) -> None:
    """Make each of ``signals`` request the stop (raise once, then only record it).

    For a process that is one run (a sweep's run): the request is never withdrawn. The
    watchdog starts here, not in the handler (starting a thread takes a lock the interrupted
    code may hold). A swallowed ``KeyboardInterrupt`` of a requested stop is reported in one
    line instead of Python's "Exception ignored" traceback.
    """
    _requested.clear()

    def stop(signum, frame):
        global _signal_name
        if _requested.is_set():
            return
        _signal_name = signal.Signals(signum).name
        _requested.set()
        raise KeyboardInterrupt

    for s in signals:
        signal.signal(s, stop)
    threading.Thread(
        target=_end_after, args=(grace_s,), name="pss-stop-watchdog", daemon=True
    ).start()
    previous = sys.unraisablehook

    def unraisable(info):
        if _requested.is_set() and info.exc_type is KeyboardInterrupt:
            _write("pss: the stop signal landed where it is ignored; stopping at the next step\n")
        else:
            previous(info)

    sys.unraisablehook = unraisable


def signal_name() -> str:
    """The name of the first stop signal this process received (``a stop signal`` before any)."""
    return _signal_name


def requested() -> bool:
    """A stop signal has arrived in this process."""
    return _requested.is_set()


def check() -> None:
    """Raise ``KeyboardInterrupt`` if a stop was requested (again, if the first was swallowed)."""
    if _requested.is_set():
        raise KeyboardInterrupt


def _write(msg: str) -> None:
    """Unbuffered stderr: the main thread may be stuck holding ``sys.stderr``'s lock."""
    try:
        os.write(2, msg.encode())
    except OSError:
        pass


def _end_after(grace_s: float) -> None:
    _requested.wait()
    time.sleep(grace_s)
    try:
        _write(
            f"pss: still running {grace_s:g} s after {_signal_name}; ending it and its "
            "workers now (the last checkpoint is the resume point)\n"
        )
        for child in multiprocessing.active_children():
            try:
                child.kill()
            except Exception:  # noqa: BLE001 - closed or already reaped by the main thread
                pass
    finally:
        os._exit(EXIT_CODE)
