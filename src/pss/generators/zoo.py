"""Built-in frozen bases shipped inside the package (``pss/assets/bases``).

``<task>_<family>.pt`` in PSS's checkpoint format; ``make bases`` regenerates them.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from pss.errors import PSSError


def bases_dir() -> Path:
    return Path(str(resources.files("pss") / "assets" / "bases"))


def builtin_checkpoint(task: str, family: str = "diffusion") -> Path:
    """Path of the shipped base for ``task`` and ``family``; a clear error when there is none."""
    path = bases_dir() / f"{task}_{family}.pt"
    if not path.is_file():
        have = sorted(p.stem for p in bases_dir().glob("*.pt"))
        raise PSSError(
            f"no built-in {family} base for task '{task}' (shipped: {have or 'none'}); "
            "pass --checkpoint, or build one with `make bases`"
        )
    return path
