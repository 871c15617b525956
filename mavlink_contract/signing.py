"""MAVLink 2 signing keys as Kestrel's bridge and agent read them from a file."""
from __future__ import annotations

import time
from pathlib import Path

__all__ = ["SIGNING_EPOCH_S", "SigningKeyError", "load_signing_key", "sign_outgoing",
           "signing_timestamp_now"]

SIGNING_EPOCH_S = 1420070400
"""2015-01-01 00:00:00 UTC, the origin of MAVLink 2 signing timestamps (10 µs units)."""


class SigningKeyError(ValueError):
    """A signing key file that cannot be read or is not 32 raw bytes or 64 hex characters."""


def load_signing_key(path: str | Path) -> bytes:
    """The 32-byte secret key in the file at ``path``: 32 raw bytes, or 64 hexadecimal
    characters (surrounding whitespace, e.g. a trailing newline, ignored). Raises
    :class:`SigningKeyError` naming the file and the problem."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"signing key {p}: {exc.strerror}") from None
    if len(raw) == 32:
        return raw
    text = raw.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise SigningKeyError(f"signing key {p}: expected 32 raw bytes or 64 hex characters, "
                          f"got {len(raw)} bytes")


def signing_timestamp_now() -> int:
    """The MAVLink 2 signing timestamp of the wall clock now (10 µs units since 2015-01-01)."""
    return int((time.time() - SIGNING_EPOCH_S) * 100_000)


def sign_outgoing(mav, key: bytes, link_id: int = 0, timestamp: int | None = None):
    """Make a pymavlink ``MAVLink`` object sign what it sends with ``key`` on ``link_id``,
    starting at ``timestamp`` (default: now); returns ``mav``."""
    s = mav.signing
    s.secret_key = key
    s.sign_outgoing = True
    s.link_id = link_id
    s.timestamp = signing_timestamp_now() if timestamp is None else timestamp
    return mav
