"""Output folders checked before any work: one check that every command runs on every folder
it will write (docs/security.md), so a bad path ends in one line naming the field, exit 2, and
nothing on disk changed.

A folder is fine when it exists as a folder, or when it can be created: its nearest existing
ancestor is a folder in which a folder can really be made (tried with a temporary folder that is
removed at once, so a read-only mount, a permission, or a pseudo-filesystem such as /proc is
found, for root too) and every missing name fits the filesystem's name length.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from pss.errors import PSSError


def check_output_dir(path: str | Path, field: str) -> Path:
    """``path`` as a :class:`Path` if it is a folder or can be created as one; otherwise a
    :class:`PSSError` line naming ``field``. Nothing is created or left behind."""
    p = Path(path)
    if p.exists():
        if not p.is_dir():
            raise PSSError(f"field '{field}': '{p}' is a file; expected a folder (new or existing)")
        if not os.access(p, os.W_OK | os.X_OK):
            raise PSSError(f"field '{field}': the folder '{p}' is not writable")
        return p
    missing: list[str] = []
    anc = p.absolute()
    while not anc.exists():
        if anc.is_symlink():  # a dangling link: mkdir would fail on it
            raise PSSError(f"field '{field}': '{anc}' is a broken symbolic link; expected a folder")
        missing.append(anc.name)
        anc = anc.parent
    if not anc.is_dir():
        raise PSSError(
            f"field '{field}': '{p}' lies under the file '{anc}'; expected a folder path"
        )
    try:
        limit = os.pathconf(anc, "PC_NAME_MAX")
    except (OSError, ValueError):
        limit = 255
    for name in missing:
        if len(os.fsencode(name)) > limit:
            raise PSSError(
                f"field '{field}': the name '{name[:40]}...' in '{p}' is longer than this "
                f"filesystem allows ({limit} bytes)"
            )
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".pss-check-", dir=anc))
    except OSError as e:
        raise PSSError(
            f"field '{field}': cannot create '{p}': '{anc}' does not take new folders "
            f"({e.strerror or type(e).__name__})"
        ) from None
    return p
