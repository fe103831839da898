"""Start ``pss serve`` in a subprocess for a test and find its address."""

from __future__ import annotations

import contextlib
import os
import queue
import re
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import pytest


@contextlib.contextmanager
def served_base(task: str, *extra: str) -> Iterator[tuple[str, subprocess.Popen]]:
    """``(url, process)`` of ``pss serve --task TASK --port 0`` in a subprocess, stopped after."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "pss.cli", "serve", "--task", task, "--port", "0", *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    lines: queue.Queue[str] = queue.Queue()

    def drain() -> None:  # read its output all along, so it never blocks on a full pipe
        for line in proc.stdout:
            lines.put(line)

    threading.Thread(target=drain, daemon=True).start()
    deadline, seen, url = time.time() + 120, [], None
    while url is None and time.time() < deadline and proc.poll() is None:
        try:
            line = lines.get(timeout=1.0)  # a bounded wait, not a blocking readline
        except queue.Empty:
            continue
        seen.append(line)
        m = re.search(r"on (ws://127\.0\.0\.1:\d+)", line)
        url = m and m.group(1)
    if url is None:
        proc.kill()
        pytest.fail("pss serve did not start:\n" + "".join(seen))
    try:
        yield url, proc
    finally:
        proc.terminate()
        proc.wait(30)
