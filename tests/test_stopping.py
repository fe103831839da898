"""A sweep's run stops once per signal: a swallowed interrupt is raised again, a hung cleanup is
ended, and a second signal does not cut the first one's cleanup (pss.utils.stopping)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from pss.utils import stopping

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")


def _start(body: str) -> subprocess.Popen:
    """A Python process running ``body`` after installing the stop for SIGTERM and SIGINT."""
    src = "import os, signal, sys, time\nfrom pss.utils import stopping\n" + textwrap.dedent(body)
    return subprocess.Popen(
        [sys.executable, "-c", src],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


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
    # The signal is delivered inside a __del__ (it sends it to itself, so the landing place is
    # certain): Python reports the exception as ignored and goes on; check() must raise it.
    p = _start(
        """
        stopping.install((signal.SIGTERM, signal.SIGINT), grace_s=60)

        class LandsHere:
            def __del__(self):
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(0.5)

        x = LandsHere()
        del x
        print("went on", flush=True)
        assert stopping.requested()
        try:
            stopping.check()
        except KeyboardInterrupt:
            print("raised by check", flush=True)
        """
    )
    out, err = p.communicate(timeout=60)
    assert p.returncode == 0, err
    assert "Exception ignored" in err and "KeyboardInterrupt" in err  # it was swallowed ...
    assert out.split() == ["went", "on", "raised", "by", "check"]  # ... and check raised it


def test_a_second_signal_does_not_cut_the_first_ones_cleanup():
    p = _start(
        """
        stopping.install((signal.SIGTERM, signal.SIGINT), grace_s=60)
        try:
            print("ready", flush=True)
            while True:
                time.sleep(0.05)
        except KeyboardInterrupt:
            print("cleaning", flush=True)
            time.sleep(1.5)  # the second and third signals arrive in here
            print("cleaned", flush=True)
            sys.exit(130)
        """
    )
    _wait_for(p, "ready")
    p.send_signal(signal.SIGTERM)
    _wait_for(p, "cleaning")
    p.send_signal(signal.SIGTERM)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert out.split() == ["cleaned"] and p.returncode == 130, err
    assert "Traceback" not in err, err


def test_a_hung_cleanup_is_ended_with_its_workers_after_the_grace_period():
    p = _start(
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
    )
    child = int(p.stdout.readline())
    t0 = time.time()
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=60)
    assert p.returncode == stopping.EXIT_CODE
    assert time.time() - t0 < 30
    assert "still running 1 s after SIGTERM" in err, err
    deadline = time.time() + 10
    while _alive(child) and time.time() < deadline:
        time.sleep(0.05)
    assert not _alive(child), f"the worker {child} outlived its run"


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
