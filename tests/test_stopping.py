"""A sweep's run stops once per signal: a swallowed interrupt is raised again, a hung cleanup is
ended, and a second signal does not cut the first one's cleanup (pss.utils.stopping)."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator

import pytest

from pss.utils import stopping

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")


@contextlib.contextmanager
def _started(body: str) -> Iterator[subprocess.Popen]:
    """A Python process running ``body`` (which installs the stop); killed if the test fails."""
    src = "import os, signal, sys, time\nfrom pss.utils import stopping\n" + textwrap.dedent(body)
    p = subprocess.Popen(
        [sys.executable, "-c", src],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        yield p
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()


def _wait_for(p: subprocess.Popen, line: str, timeout: float = 60.0) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        got = p.stdout.readline()
        if got.strip() == line:
            return
        if not got and p.poll() is not None:
            break
    p.kill()
    pytest.fail(f"never printed {line!r}: {p.communicate()}")


def test_an_interrupt_swallowed_where_it_landed_is_raised_again_by_check():
    # The signal is delivered inside a __del__: os.kill to its own pid runs the handler before
    # it returns, so the landing place is certain. Python goes on after an exception raised in
    # a __del__; check() must raise it again.
    with _started(
        """
        stopping.install((signal.SIGTERM, signal.SIGINT), grace_s=60)

        class LandsHere:
            def __del__(self):
                os.kill(os.getpid(), signal.SIGTERM)

        x = LandsHere()
        del x
        print("went on", flush=True)
        assert stopping.requested()
        try:
            stopping.check()
        except KeyboardInterrupt:
            print("raised by check", flush=True)
        """
    ) as p:
        out, err = p.communicate(timeout=60)
    assert p.returncode == 0, err
    assert out.split() == ["went", "on", "raised", "by", "check"]  # swallowed, then raised
    # one line instead of Python's "Exception ignored ... Traceback" in the run's log
    assert "Traceback" not in err and "landed where it is ignored" in err, err


def test_an_unrelated_unraisable_exception_keeps_pythons_report():
    with _started(
        """
        stopping.install((signal.SIGTERM,), grace_s=60)

        class Broken:
            def __del__(self):
                raise ValueError("not a stop")

        x = Broken()
        del x
        """
    ) as p:
        _, err = p.communicate(timeout=60)
    assert "ValueError: not a stop" in err and "landed where" not in err, err


def test_a_second_signal_does_not_cut_the_first_ones_cleanup():
    with _started(
        """
        stopping.install((signal.SIGTERM, signal.SIGINT), grace_s=60)
        try:
            print("ready", flush=True)
            while True:
                time.sleep(0.05)
        except KeyboardInterrupt:
            print("cleaning", flush=True)
            sys.stdin.readline()  # the cleanup lasts until the test has sent two more signals
            print("cleaned", flush=True)
            sys.exit(130)
        """
    ) as p:
        _wait_for(p, "ready")
        p.send_signal(signal.SIGTERM)
        _wait_for(p, "cleaning")
        p.send_signal(signal.SIGTERM)
        p.send_signal(signal.SIGINT)
        time.sleep(0.5)  # delivered while the cleanup waits
        out, err = p.communicate("go\n", timeout=60)
    assert out.split() == ["cleaned"] and p.returncode == 130, err
    assert "Traceback" not in err, err


def test_a_hung_cleanup_is_ended_with_its_workers_after_the_grace_period():
    with _started(
        """
        import multiprocessing as mp

        def worker():
            signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a worker that would outlive its run
            while True:
                time.sleep(1)

        child = mp.get_context("fork").Process(target=worker, daemon=True)
        child.start()
        stopping.install((signal.SIGTERM, signal.SIGINT), grace_s=1.0)
        try:
            print(child.pid, flush=True)
            while True:
                time.sleep(0.05)
        except KeyboardInterrupt:
            time.sleep(600)  # a cleanup that never ends (a worker that never answers)
        """
    ) as p:
        child = int(p.stdout.readline())
        try:
            t0 = time.time()
            p.send_signal(signal.SIGTERM)
            p.wait(timeout=60)
            assert p.returncode == stopping.EXIT_CODE
            assert time.time() - t0 < 30
            deadline = time.time() + 10
            while _alive(child) and time.time() < deadline:
                time.sleep(0.05)
            assert not _alive(child), f"the worker {child} outlived its run"
            # read once the worker, which shares the pipe, is gone (EOF)
            assert "still running 1 s after SIGTERM" in p.stderr.read()
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.kill(child, signal.SIGKILL)


def _alive(pid: int) -> bool:
    """``pid`` runs (a zombie, dead but not yet reaped by whoever adopted it, does not)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False
    except OSError:  # no /proc: ask the kernel
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True
