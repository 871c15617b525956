"""Link URLs: the one reading of the connection strings Kestrel's commands accept.

Accepted forms (``HOST`` may be empty: the caller picks the default; ``//`` after the scheme's
colon is MAVSDK's spelling and means the same):

- ``udpin:HOST:PORT`` — bind HOST:PORT and wait for the peer to speak (``udp:`` and MAVSDK's
  ``udp://`` mean the same); port 0: any free port.
- ``udpout:HOST:PORT`` — send to HOST:PORT from an ephemeral local port.
- ``tcp:HOST:PORT`` — connect to a TCP server (MAVSDK's ``tcpout://`` means the same).
- ``tcpin:HOST:PORT`` — listen for a TCP client; port 0: any free port.
- ``/dev/ttyX[,BAUD]`` (pymavlink's way) or ``serial:///dev/ttyX[:BAUD]`` (MAVSDK's) — a serial
  device, BAUD in bit/s.

:func:`parse_link_url` refuses anything else with a :class:`LinkUrlError` (a ValueError) that
says what is wrong; :meth:`LinkUrl.pymavlink` and :meth:`LinkUrl.mavsdk` write a parsed URL
back in each library's spelling. Which schemes a command takes, which default host an empty
one means, and whether a host must resolve are the command's own business.
"""
from __future__ import annotations

import enum
from collections.abc import Iterable
from dataclasses import dataclass

__all__ = ["DEFAULT_SERIAL_BAUD", "LinkUrl", "LinkUrlError", "Scheme", "parse_link_url"]

_FORM = {"udpin": "udpin:HOST:PORT", "udpout": "udpout:HOST:PORT", "tcp": "tcp:HOST:PORT",
         "tcpin": "tcpin:HOST:PORT", "serial": "a serial device /dev/ttyX[,BAUD]"}
"""Each scheme's form, as error messages name it."""

DEFAULT_SERIAL_BAUD = 57600
"""Bit/s MAVSDK is given for a serial device whose URL names no baud rate (its URL needs
one; pymavlink picks its own default)."""


class Scheme(enum.Enum):
    """How a link reaches its peer."""

    UDPIN = "udpin"
    """Bind a UDP port; the peer speaks first."""
    UDPOUT = "udpout"
    """Send UDP datagrams to a fixed address."""
    TCP = "tcp"
    """Connect to a TCP server."""
    TCPIN = "tcpin"
    """Listen for a TCP client."""
    SERIAL = "serial"
    """A serial device."""

    @property
    def binds(self) -> bool:
        """True where this side binds the port (and port 0 means any free one)."""
        return self in (Scheme.UDPIN, Scheme.TCPIN)

    @property
    def is_udp(self) -> bool:
        return self in (Scheme.UDPIN, Scheme.UDPOUT)


_SCHEMES = {"udpin": Scheme.UDPIN, "udp": Scheme.UDPIN, "udpout": Scheme.UDPOUT,
            "tcp": Scheme.TCP, "tcpout": Scheme.TCP, "tcpin": Scheme.TCPIN}
"""Every spelling of a network scheme before its colon → the scheme it means."""


class LinkUrlError(ValueError):
    """A link URL that cannot be read; the message quotes it and says why."""


@dataclass(frozen=True)
class LinkUrl:
    """A parsed link URL."""

    scheme: Scheme
    """How the link reaches its peer."""
    host: str = ""
    """Network schemes: the host as written ("" when none was; the caller picks the default);
    serial: ""."""
    port: int = 0
    """Network schemes: the port (0 only where the scheme binds: any free port); serial: 0."""
    device: str = ""
    """Serial: the device path; network schemes: ""."""
    baud: int | None = None
    """Serial: the baud rate, bit/s, None when the URL names none; network schemes: None."""

    def pymavlink(self) -> str:
        """The URL as ``mavutil.mavlink_connection`` reads it."""
        if self.scheme is Scheme.SERIAL:
            return self.device if self.baud is None else f"{self.device},{self.baud}"
        return f"{self.scheme.value}:{self.host}:{self.port}"

    def mavsdk(self) -> str:
        """The URL as MAVSDK's ``add_any_connection`` reads it (an empty host of a binding
        scheme is all interfaces, 0.0.0.0)."""
        if self.scheme is Scheme.SERIAL:
            return f"serial://{self.device}:{self.baud or DEFAULT_SERIAL_BAUD}"
        scheme = "tcpout" if self.scheme is Scheme.TCP else self.scheme.value
        host = self.host or ("0.0.0.0" if self.scheme.binds else "")
        return f"{scheme}://{host}:{self.port}"

    def __str__(self) -> str:
        return self.pymavlink()


def _baud(text: str, url: str) -> int:
    if not text.isdigit() or int(text) == 0:
        raise LinkUrlError(f"{url!r}: baud rate {text!r} is not a positive whole number")
    return int(text)


def _serial(device: str, baud: str | None, url: str) -> LinkUrl:
    if not device.startswith("/") or device == "/":
        raise LinkUrlError(f"{url!r}: expected a serial device path such as /dev/ttyUSB0")
    return LinkUrl(Scheme.SERIAL, device=device, baud=None if baud is None else _baud(baud, url))


def _network(scheme: Scheme, form: str, rest: str, url: str) -> LinkUrl:
    """``rest`` (what follows the scheme's colon) as HOST:PORT; ``form``: the form error
    messages name."""
    if rest.startswith("//"):
        rest = rest[2:]
    host, sep, port_s = rest.rpartition(":")
    if not sep or not port_s.isdigit():
        raise LinkUrlError(f"{url!r}: expected {form} (a port number after the last ':')")
    if ":" in host or "/" in host:
        raise LinkUrlError(f"{url!r}: host {host!r} may contain neither ':' nor '/' "
                           f"(expected {form})")
    port = int(port_s)
    if port > 65535:
        raise LinkUrlError(f"{url!r}: port {port} is not in 1..65535")
    if port == 0 and not scheme.binds:
        raise LinkUrlError(f"{url!r}: port 0: {scheme.value} needs the peer's port "
                           f"(1..65535)")
    return LinkUrl(scheme, host=host, port=port)


def _forms(schemes) -> str:
    names = [_FORM[s.value] for s in Scheme if s in schemes]
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " or " + names[-1]


def parse_link_url(text: str, default_scheme: Scheme | None = None,
                   schemes: Iterable[Scheme] = tuple(Scheme)) -> LinkUrl:
    """Read a link URL (the forms in this module's docstring; surrounding blanks ignored).

    ``default_scheme``: the scheme of a bare ``HOST:PORT`` (None: a bare one is refused);
    ``schemes``: those the caller takes (any other is refused before its form is read, and
    messages name only these). Raises :class:`LinkUrlError` saying what is wrong."""
    schemes = frozenset(schemes)
    url = text.strip()
    head, sep, rest = url.partition(":")
    name = head.lower()
    if sep and name in _SCHEMES:
        scheme = _SCHEMES[name]
    elif (sep and name == "serial") or url.startswith("/"):
        scheme = Scheme.SERIAL
    elif default_scheme is not None and default_scheme is not Scheme.SERIAL and url:
        name, rest, scheme = "", url, default_scheme  # a bare HOST:PORT
    else:
        raise LinkUrlError(f"{text!r}: not a connection URL (expected {_forms(schemes)})")
    if scheme not in schemes:
        raise LinkUrlError(f"{text!r}: scheme {scheme.value!r} is not accepted here "
                           f"(expected {_forms(schemes)})")
    if scheme is not Scheme.SERIAL:
        form = f"{name}:HOST:PORT" if name else f"HOST:PORT or {scheme.value}:HOST:PORT"
        return _network(scheme, form, rest, text)
    if url.startswith("/"):
        device, comma, baud = url.partition(",")
        return _serial(device, baud if comma else None, text)
    if not rest.startswith("//"):
        raise LinkUrlError(f"{text!r}: expected serial:///dev/ttyX[:BAUD]")
    device, colon, baud = rest[2:].rpartition(":")
    if not colon:  # no baud rate: the whole rest is the device
        device, baud = rest[2:], None
    return _serial(device, baud, text)
