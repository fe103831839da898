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


def read_json(path: str | Path, what: str = "file") -> Any:
    """A JSON file; a missing, truncated or damaged one is one :class:`PSSError` line naming it."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise PSSError(f"{what} '{path}' does not exist") from None
    except (OSError, UnicodeDecodeError) as e:
        raise PSSError(f"{what} '{path}' cannot be read ({type(e).__name__}: {e})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise PSSError(
            f"{what} '{path}' is not valid JSON (truncated or damaged at line {e.lineno}, "
            f"column {e.colno}); expected the JSON file PSS writes"
        ) from None


def save_npz(path: str | Path, **arrays: Any) -> None:
    """``numpy.savez`` to a temporary file, then one rename: a kill never leaves half a file."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def load_npz(path: str | Path, what: str, keys: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` file, read with ``allow_pickle=False``: object arrays (which
    would unpickle), truncated or damaged files and missing ``keys`` each raise one
    :class:`PSSError` line naming the file and what was expected."""
    import zipfile

    path = Path(path)
    if not path.is_file():
        raise PSSError(f"{what} '{path}' does not exist")
    _check_declared_sizes(path, what)
    try:
        with np.load(path, allow_pickle=False) as f:
            out = {k: f[k] for k in f.files}
    except ValueError as e:
        if "allow_pickle" in str(e) or "Object arrays" in str(e):
            raise PSSError(
                f"{what} '{path}' holds object arrays (pickled Python objects); refused: PSS "
                "reads numeric arrays only"
            ) from None
        raise PSSError(
            f"{what} '{path}' is damaged ({e}); expected an .npz of numeric arrays"
        ) from None
    except (zipfile.BadZipFile, EOFError, OSError, KeyError, MemoryError) as e:
        raise PSSError(
            f"{what} '{path}' is truncated or damaged ({type(e).__name__}); expected an .npz "
            "written by numpy.savez"
        ) from None
    missing = [k for k in keys if k not in out]
    if missing:
        raise PSSError(f"{what} '{path}' lacks the array(s) {missing}; expected {list(keys)}")
    bad = [k for k, v in out.items() if v.dtype.kind not in "biufUS"]
    if bad:
        raise PSSError(f"{what} '{path}' has arrays of unexpected type {bad}; expected numbers")
    return out


DEFLATE_MAX_RATIO = 1032
"""The largest expansion deflate can give (1032:1): a member that claims more is lying."""


def _check_declared_sizes(path: Path, what: str) -> None:
    """Refuse an ``.npz`` whose members declare more data than the file can hold, before numpy
    allocates it: each ``.npy`` header's shape x itemsize must fit the member's stated size,
    and that size must fit the bytes really stored (a 200-byte file declaring 1e11 floats would
    otherwise ask for 745 GiB). Damage that this cannot read is left to numpy's own errors."""
    import zipfile

    from numpy.lib import format as npy

    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError, EOFError):
        return  # not a zip: np.load's own error says so
    size = path.stat().st_size
    with zf:
        for info in zf.infolist():
            stored = info.compress_size
            if stored > size or (
                info.compress_type == zipfile.ZIP_STORED and info.file_size != stored
            ):
                raise PSSError(
                    f"{what} '{path}': member '{info.filename}' claims {info.file_size:,} bytes "
                    f"but the file holds {size:,}; it is damaged or forged"
                )
            if info.file_size > DEFLATE_MAX_RATIO * max(stored, 1) + 1024:
                raise PSSError(
                    f"{what} '{path}': member '{info.filename}' claims {info.file_size:,} bytes "
                    f"from {stored:,} compressed, more than deflate can give; it is forged"
                )
            try:  # numpy loads any member that starts with the .npy magic, whatever its name
                with zf.open(info) as f:
                    version = npy.read_magic(f)
                    shape, _, dtype = (
                        npy.read_array_header_1_0(f)
                        if version == (1, 0)
                        else npy.read_array_header_2_0(f)
                    )
                    header = f.tell()
            except Exception:  # noqa: BLE001 - not an array, or a header numpy's error names
                continue
            declared = int(np.prod(shape, dtype=np.float64) * max(dtype.itemsize, 1))
            if declared > info.file_size - header:
                raise PSSError(
                    f"{what} '{path}': array '{info.filename.removesuffix('.npy')}' declares shape "
                    f"{tuple(shape)} ({declared:,} bytes) but its member holds "
                    f"{max(info.file_size - header, 0):,}; it is damaged or forged"
                )


class JsonlLog:
    """Append-only ``*.jsonl``: one JSON object per line, flushed at every write.

    It counts its complete lines, so a checkpoint can record how much of the log it covers and a
    resume can cut the rest (:meth:`truncate_lines`): a resumed run leaves no trace of the work
    it redoes.
    """

    def __init__(self, path: str | Path, stamp: bool = True) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.lines = self._count()
        self.stamp = stamp
        """Add the wall time (``time``) to each record; off for a log that must be a pure
        function of its run's seed (a robot session on a virtual clock)."""

    def _count(self) -> int:
        if not self.path.exists():
            return 0
        with open(self.path, "rb") as f:
            return f.read().count(b"\n")

    def truncate_lines(self, n: int) -> None:
        """Keep the first ``n`` complete lines (and drop a line cut short by a kill)."""
        keep: list[str] = []
        if self.path.exists():
            with open(self.path) as f:
                for line in f:
                    if len(keep) >= n or not line.endswith("\n"):
                        break
                    keep.append(line)
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text("".join(keep))
        os.replace(tmp, self.path)
        self.lines = len(keep)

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
        self.lines = len(keep)

    def write(self, **record: Any) -> None:
        if self.stamp:
            record.setdefault("time", time.time())
        with open(self.path, "a") as f:
            f.write(dumps(record, indent=None) + "\n")
        self.lines += 1

    def records(self) -> list[dict[str, Any]]:
        """Every complete line as a dict (a line cut short by a kill is skipped)."""
        if not self.path.exists():
            return []
        out = []
        for line in self.path.read_text().splitlines():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                continue
        return out


def available_memory_bytes() -> int | None:
    """The memory this process can still take: the kernel's ``MemAvailable``
    (``/proc/meminfo``), or less where a cgroup limits the process (a container: v2
    ``memory.max`` - ``memory.current``, v1 ``limit_in_bytes`` - ``usage_in_bytes``). None where
    neither is known (not Linux)."""
    found: list[int] = []
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    found.append(int(line.split()[1]) * 1024)
                    break
    except (OSError, ValueError, IndexError):
        pass
    for limit, usage in (
        ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
        (
            "/sys/fs/cgroup/memory/memory.limit_in_bytes",
            "/sys/fs/cgroup/memory/memory.usage_in_bytes",
        ),
    ):
        try:
            cap = Path(limit).read_text().strip()
            if cap != "max" and int(cap) < 2**60:  # v1 writes a huge number for "no limit"
                found.append(max(0, int(cap) - int(Path(usage).read_text())))
            break
        except (OSError, ValueError):
            continue
    return min(found) if found else None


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
