"""Reading and writing torch files safely.

Every file a user may have received (a PSS or DPPO generator, a run's checkpoints, an actor) is
read with ``torch.load(weights_only=True)``: tensors, numbers, strings and plain containers only,
never code. Whatever goes wrong is reported in one line that says what the file is and what was
expected, without torch's internals (nor its advice to retry with ``weights_only=False``).
"""

from __future__ import annotations

import os
import pickle
import re
import warnings
from pathlib import Path
from typing import Any

import torch

from pss.errors import PSSError


class CheckpointError(PSSError):
    """A checkpoint that cannot be read or does not match what was expected."""


def atomic_torch_save(obj: Any, path: str | Path) -> None:
    """``torch.save`` to a temporary file then rename: a kill never leaves a half-written file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def safe_torch_load(
    path: str | Path, what: str = "checkpoint", map_location: Any = "cpu"
) -> dict[str, Any]:
    """Load a dict written by ``torch.save`` without executing code; one-line errors.

    ``what`` names the file in messages ("checkpoint", "run checkpoint", ...).
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{what} '{path}' does not exist")
    if path.stat().st_size == 0:
        raise CheckpointError(
            f"{what} '{path}' is empty (0 bytes); expected a file written by torch.save"
        )
    try:
        with warnings.catch_warnings():  # torch's own advice ("please file an issue") is not ours
            warnings.simplefilter("ignore")
            obj = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch raises many kinds on damaged files
        found = (
            re.search(r"GLOBAL ([\w.]+)", str(e)) if isinstance(e, pickle.UnpicklingError) else None
        )
        if found:
            raise CheckpointError(
                f"{what} '{path}' holds pickled Python objects ({found.group(1)}), not only "
                "tensors and plain containers; refused: PSS never runs code from a file"
            ) from None
        if isinstance(e, EOFError) or "zip" in str(e) or "central directory" in str(e):
            raise CheckpointError(
                f"{what} '{path}' is truncated or corrupt ({type(e).__name__}); expected a complete "
                "file written by torch.save"
            ) from None
        raise CheckpointError(
            f"{what} '{path}' is not a torch checkpoint or is damaged ({type(e).__name__}); "
            "expected a file written by torch.save"
        ) from None
    if not isinstance(obj, dict):
        raise CheckpointError(f"{what} '{path}' holds a {type(obj).__name__}, expected a dict")
    return obj
