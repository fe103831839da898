"""Importing a user's ``module:attribute`` (a robot adapter, an env factory) with one error line."""

from __future__ import annotations

import importlib
from typing import Any

from pss.errors import PSSError


def import_attribute(module: str, attr: str, where: str) -> Any:
    """``module.attr`` (None when the module has no such attribute); a module that fails to
    import, whatever the reason, is one :class:`PSSError` line starting with ``where``."""
    try:
        mod = importlib.import_module(module)
    except Exception as e:  # noqa: BLE001 - a user's import may fail in any way
        raise PSSError(
            f"{where}: cannot import module '{module}' ({type(e).__name__}: {e})"
        ) from None
    return getattr(mod, attr, None)
