"""How ``kestrel`` subcommands report errors and warnings: on stderr, one line each, as
written — no markup interpretation of user text (``cfg/[bold]x.toml`` stays as it is), no
wrapping at the terminal's width, no colour codes in a pipe or a log file."""
from __future__ import annotations

import sys

__all__ = ["error", "warning"]


def _line(text: str) -> str:
    return " ".join(str(text).splitlines())  # one line, whatever the message holds


def error(command: str, message: str) -> None:
    """``kestrel COMMAND: MESSAGE`` on stderr: a failure, or why the command stopped (the
    caller returns the exit code)."""
    print(f"kestrel {command}: {_line(message)}", file=sys.stderr, flush=True)


def warning(command: str, message: str) -> None:
    """``kestrel COMMAND: warning: MESSAGE`` on stderr."""
    print(f"kestrel {command}: warning: {_line(message)}", file=sys.stderr, flush=True)



LOG_LEVELS = ("debug", "info", "warning", "error")
"""``--log-level`` choices (as ``kestrel bridge``'s)."""


def add_log_level(p, default: str) -> None:
    """``--log-level`` on a subcommand's parser: what its Python logging prints on stderr."""
    p.add_argument("--log-level", choices=LOG_LEVELS, default=default,
                   help=f"log messages printed on stderr from this level up (default {default})")


def setup_logging(level: str) -> None:
    """Log records on stderr, ``LEVEL name: message``, from ``level`` up."""
    import logging
    logging.basicConfig(level=getattr(logging, level.upper()), stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s", force=True)
