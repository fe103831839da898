"""One exception type for every user-facing input error.

The CLI catches :class:`PSSError` and prints its message as a single line, so each message
must name the offending field and the expected form.
"""


class PSSError(ValueError):
    """A bad input (argument, file, config field) with a one-line explanation."""


class MissingExtraError(PSSError, ImportError):
    """An optional dependency is absent; the message names the extra to install."""

    def __init__(self, module: str, extra: str, what: str) -> None:
        super().__init__(
            f"{what} needs the '{module}' package: install it with  pip install 'pss[{extra}]'  "
            f"(or scripts/bootstrap.sh {extra})"
        )


class ConfigError(PSSError):
    """A configuration value outside what a component accepts (a width, a step count, a name)."""
