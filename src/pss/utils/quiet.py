"""Keep the simulators' import banners out of the user's terminal.

robosuite logs a page of warnings at import (no private macro file, optional robot models, an IK
backend) and gymnasium-robotics prints a notice about Adroit reward versions; neither concerns
PSS's tasks. Set ``PSS_SIM_BANNERS=1`` to see them again.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
from collections.abc import Iterator


def banners_wanted() -> bool:
    return os.environ.get("PSS_SIM_BANNERS", "") not in ("", "0")


class _BelowError(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno >= logging.ERROR


@contextlib.contextmanager
def quiet_import(logger_names: tuple[str, ...] = ()) -> Iterator[None]:
    """Import inside this block with ``stderr``/``stdout`` captured and the named loggers
    limited to errors (the filter stays, so later warnings of the same kind stay quiet too).
    What was captured is printed again if the import fails, so nothing that explains a failure
    is lost."""
    if banners_wanted():
        yield
        return
    for name in logger_names:
        logger = logging.getLogger(name)
        if not any(isinstance(f, _BelowError) for f in logger.filters):
            logger.addFilter(_BelowError())
    buf = io.StringIO()
    try:
        with contextlib.redirect_stderr(buf), contextlib.redirect_stdout(buf):
            yield
    except BaseException:
        import sys

        sys.stderr.write(buf.getvalue())
        raise
