"""The one reading of link URLs (mavlink_contract.urls): every accepted form, each refusal, and
the spellings written back for pymavlink and MAVSDK."""
from __future__ import annotations

import pytest

from mavlink_contract.urls import LinkUrl, LinkUrlError, Scheme, parse_link_url


@pytest.mark.parametrize("text,expected", [
    ("udpin:0.0.0.0:14540", LinkUrl(Scheme.UDPIN, "0.0.0.0", 14540)),
    ("udp:127.0.0.1:14550", LinkUrl(Scheme.UDPIN, "127.0.0.1", 14550)),
    ("udpout:10.0.0.2:14540", LinkUrl(Scheme.UDPOUT, "10.0.0.2", 14540)),
    ("tcp:localhost:5760", LinkUrl(Scheme.TCP, "localhost", 5760)),
    ("tcpin:0.0.0.0:5760", LinkUrl(Scheme.TCPIN, "0.0.0.0", 5760)),
    # MAVSDK's spellings
    ("udpin://0.0.0.0:14540", LinkUrl(Scheme.UDPIN, "0.0.0.0", 14540)),
    ("udp://:14540", LinkUrl(Scheme.UDPIN, "", 14540)),
    ("udpout://192.168.1.5:14550", LinkUrl(Scheme.UDPOUT, "192.168.1.5", 14550)),
    ("tcpout://host.example:5760", LinkUrl(Scheme.TCP, "host.example", 5760)),
    ("tcp://127.0.0.1:5760", LinkUrl(Scheme.TCP, "127.0.0.1", 5760)),
    ("tcpin://:5760", LinkUrl(Scheme.TCPIN, "", 5760)),
    # an empty host, port 0 where this side binds, case and blanks
    ("udpin::14540", LinkUrl(Scheme.UDPIN, "", 14540)),
    ("udpin:127.0.0.1:0", LinkUrl(Scheme.UDPIN, "127.0.0.1", 0)),
    ("tcpin:127.0.0.1:0", LinkUrl(Scheme.TCPIN, "127.0.0.1", 0)),
    ("  UDPOUT:127.0.0.1:65535\n", LinkUrl(Scheme.UDPOUT, "127.0.0.1", 65535)),
    # serial
    ("/dev/ttyUSB0", LinkUrl(Scheme.SERIAL, device="/dev/ttyUSB0")),
    ("/dev/ttyACM0,921600", LinkUrl(Scheme.SERIAL, device="/dev/ttyACM0", baud=921600)),
    ("serial:///dev/ttyS1:57600", LinkUrl(Scheme.SERIAL, device="/dev/ttyS1", baud=57600)),
    ("serial:///dev/ttyS1", LinkUrl(Scheme.SERIAL, device="/dev/ttyS1")),
])
def test_every_accepted_form(text, expected):
    assert parse_link_url(text) == expected


@pytest.mark.parametrize("text,needle", [
    ("", "not a connection URL"),
    ("nonsense", "not a connection URL"),
    ("127.0.0.1:14540", "not a connection URL"),  # bare HOST:PORT without a default scheme
    ("mcast:239.0.0.1:14550", "not a connection URL"),
    ("udpin:127.0.0.1:abc", "expected udpin:HOST:PORT"),
    ("udpin:127.0.0.1", "expected udpin:HOST:PORT"),
    ("udp:14540", "expected udp:HOST:PORT"),
    ("tcp:localhost", "expected tcp:HOST:PORT"),
    ("udpout:127.0.0.1:-1", "expected udpout:HOST:PORT"),
    ("udpin:127.0.0.1:99999", "port 99999 is not in 1..65535"),
    ("udpout:127.0.0.1:0", "port 0: udpout needs the peer's port"),
    ("tcp:127.0.0.1:0", "port 0: tcp needs the peer's port"),
    ("udpin:a:b:14540", "host 'a:b' may contain neither"),
    ("udpin:///0.0.0.0:14540", "host '/0.0.0.0' may contain neither"),
    ("/dev/ttyUSB0,fast", "baud rate 'fast' is not a positive whole number"),
    ("/dev/ttyUSB0,0", "baud rate '0'"),
    ("serial:///dev/ttyUSB0:fast", "baud rate 'fast'"),
    ("serial:/dev/ttyUSB0", "expected serial:///dev/ttyX[:BAUD]"),
    ("serial://ttyUSB0:57600", "expected a serial device path"),
    ("/", "expected a serial device path"),
])
def test_each_refusal_says_why(text, needle):
    with pytest.raises(LinkUrlError) as info:
        parse_link_url(text)
    assert needle in str(info.value)
    assert repr(text) in str(info.value)  # the message quotes what was given
    assert isinstance(info.value, ValueError)


def test_a_bare_host_port_takes_the_default_scheme():
    assert parse_link_url("127.0.0.1:16000", Scheme.UDPIN) == LinkUrl(Scheme.UDPIN,
                                                                       "127.0.0.1", 16000)
    assert parse_link_url(":0", Scheme.UDPIN) == LinkUrl(Scheme.UDPIN, "", 0)
    # a scheme written out wins over the default
    assert parse_link_url("udpout:h:1", Scheme.UDPIN).scheme is Scheme.UDPOUT
    with pytest.raises(LinkUrlError, match="expected HOST:PORT or udpout:HOST:PORT"):
        parse_link_url("nowhere", Scheme.UDPOUT)
    with pytest.raises(LinkUrlError, match="port 0: udpout"):
        parse_link_url("127.0.0.1:0", Scheme.UDPOUT)


def test_a_caller_names_the_schemes_it_takes():
    udp = (Scheme.UDPIN, Scheme.UDPOUT)
    assert parse_link_url("udp://:14540", schemes=udp).scheme is Scheme.UDPIN
    for text, needle in (
        ("tcp:1.2.3.4:5", "scheme 'tcp' is not accepted here (expected udpin:HOST:PORT or "
                          "udpout:HOST:PORT)"),
        # refused for its scheme before its (bad) form is read
        ("serial:/dev/ttyUSB0", "scheme 'serial' is not accepted here"),
        ("/dev/ttyUSB0,fast", "scheme 'serial' is not accepted here"),
        ("nonsense", "not a connection URL (expected udpin:HOST:PORT or udpout:HOST:PORT)"),
    ):
        with pytest.raises(LinkUrlError) as info:
            parse_link_url(text, schemes=udp)
        assert needle in str(info.value)
    with pytest.raises(LinkUrlError, match=r"expected udpout:HOST:PORT\)$"):
        parse_link_url("udpin:h:1", Scheme.UDPOUT, schemes=(Scheme.UDPOUT,))
    with pytest.raises(LinkUrlError, match="not a connection URL .*or a serial device"):
        parse_link_url("nonsense")  # all schemes: every form is named


@pytest.mark.parametrize("text,pymavlink,mavsdk", [
    ("udpin:0.0.0.0:14540", "udpin:0.0.0.0:14540", "udpin://0.0.0.0:14540"),
    ("udp::14540", "udpin::14540", "udpin://0.0.0.0:14540"),
    ("udpout://127.0.0.1:14550", "udpout:127.0.0.1:14550", "udpout://127.0.0.1:14550"),
    ("tcp:127.0.0.1:5760", "tcp:127.0.0.1:5760", "tcpout://127.0.0.1:5760"),
    ("tcpin::5760", "tcpin::5760", "tcpin://0.0.0.0:5760"),
    ("/dev/ttyUSB0,115200", "/dev/ttyUSB0,115200", "serial:///dev/ttyUSB0:115200"),
    ("serial:///dev/ttyUSB0", "/dev/ttyUSB0", "serial:///dev/ttyUSB0:57600"),
])
def test_written_back_for_pymavlink_and_mavsdk(text, pymavlink, mavsdk):
    u = parse_link_url(text)
    assert u.pymavlink() == str(u) == pymavlink
    assert u.mavsdk() == mavsdk
    assert parse_link_url(pymavlink) == u
    back = parse_link_url(mavsdk)  # MAVSDK's spelling reads back as the same link
    assert (back.scheme, back.port, back.device) == (u.scheme, u.port, u.device)


def test_scheme_properties():
    assert [s for s in Scheme if s.binds] == [Scheme.UDPIN, Scheme.TCPIN]
    assert [s for s in Scheme if s.is_udp] == [Scheme.UDPIN, Scheme.UDPOUT]


def test_a_launched_bridge_speaks_udp_and_its_client_takes_the_other_side(tmp_path):
    """LaunchConfig's endpoint is one of the URL parser's schemes (no second enum of them):
    the bridge's own URL and its client's are the two UDP sides; anything else is refused."""
    from mission.launch import BridgeProcess, LaunchConfig

    log = tmp_path / "bridge.log"
    b = BridgeProcess(LaunchConfig(port=14999, endpoint=Scheme.UDPOUT, log_path=log))
    assert parse_link_url(b.mavlink_url).scheme is Scheme.UDPOUT
    assert parse_link_url(b.client_url).scheme is Scheme.UDPIN
    assert BridgeProcess(LaunchConfig(port=14999, log_path=log)).client_url == "udpout:127.0.0.1:14999"
    with pytest.raises(ValueError, match="udpin or udpout"):
        LaunchConfig(endpoint=Scheme.TCP)
