"""Helpers shared across layers: device choice, JSON files, metric logs, git revision."""

from __future__ import annotations

import json
import math
import os
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pss.errors import PSSError


def resolve_device(name: str) -> torch.device:
    """``"auto"`` -> CUDA when available, else CPU; anything else is passed to ``torch.device``."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(name)
    except RuntimeError as e:
        raise PSSError(f"field 'device' must be auto, cpu, cuda or cuda:N, got '{name}'") from e
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise PSSError(
            f"field 'device' is '{name}' but no CUDA device is available; use --device cpu"
        )
    return dev


def derive_seed(base: int, stream: str, index: int = 0) -> int:
    """A seed for the named random ``stream`` (and its ``index``-th instance) of a run seeded
    ``base``: independent streams from one number, instead of ad-hoc offsets like ``seed + 13``.

    Values lie in ``[0, 2**31 - 2**16)`` so that a vector env may add a worker index.
    """
    import zlib

    ss = np.random.SeedSequence([int(base) & 0xFFFFFFFF, zlib.crc32(stream.encode()), int(index)])
    return int(ss.generate_state(1, np.uint32)[0]) % (2**31 - 2**16)


def _default(o: Any) -> Any:
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    if isinstance(o, torch.Tensor):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def dumps(obj: Any, indent: int | None = 2) -> str:
    return json.dumps(obj, indent=indent, default=_default)


def write_json(path: str | Path, obj: Any) -> None:
    """Atomic JSON write."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(dumps(obj) + "\n")
    os.replace(tmp, path)


def read_json(path: str | Path) -> Any:
    return json.loads(Path(path).read_text())


class JsonlLog:
    """Append-only ``metrics.jsonl``: one JSON object per line, flushed at every write."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)

    def truncate(self, key: str, last: float) -> None:
        """Drop records whose ``key`` exceeds ``last`` (work a killed run logged after its last
        saved state, which the resumed run will redo)."""
        if not self.path.exists():
            return
        keep = []
        for line in self.path.read_text().splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut short by the kill
            if rec.get(key, -math.inf) <= last:
                keep.append(line)
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text("".join(k + "\n" for k in keep))
        os.replace(tmp, self.path)

    def write(self, **record: Any) -> None:
        record.setdefault("time", time.time())
        with open(self.path, "a") as f:
            f.write(dumps(record, indent=None) + "\n")


def git_revision() -> str:
    try:
        return (
            subprocess.check_output(
                ["git", "rev-parse", "--short", "HEAD"],
                cwd=Path(__file__).resolve().parent,
                stderr=subprocess.DEVNULL,
                text=True,
            ).strip()
            or "unknown"
        )
    except Exception:
        return "unknown"


def torch_rng_state() -> dict[str, Any]:
    state = {"torch": torch.get_rng_state(), "numpy": np.random.get_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def progress_bar(**kwargs: Any):
    """A tqdm bar that redraws often on a terminal and rarely in a log file (CI, nohup).

    Off a terminal it redraws at most every 5 s, and a postfix change never forces a redraw
    (tqdm's ``set_postfix`` refreshes immediately by default: one line per call in a log).
    """
    import sys

    from tqdm.auto import tqdm

    class _Bar(tqdm):  # type: ignore[misc, valid-type]
        def set_postfix(self, ordered_dict=None, refresh=False, **kw):  # noqa: D102
            super().set_postfix(ordered_dict, refresh=refresh, **kw)

        def set_postfix_str(self, s="", refresh=False):  # noqa: D102
            super().set_postfix_str(s, refresh=refresh)

    kwargs.setdefault("mininterval", 0.5 if sys.stderr.isatty() else 5.0)
    kwargs.setdefault("dynamic_ncols", True)
    return _Bar(**kwargs)
