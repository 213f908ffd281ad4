"""Connection strings as MAVSDK, pymavlink and MAVROS write them; refusals that say why
and list what is accepted; nothing but ConfigError, whatever the string."""

from __future__ import annotations

import asyncio
import re
import tomllib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from doa_daemon.config import Config, config_from_mapping
from doa_daemon.connection import ACCEPTED_FORMS, ConnectionSpec, parse_connection
from doa_daemon.errors import ConfigError
from doa_daemon.px4.link import MavlinkCodec, MavlinkEndpoint

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.mark.parametrize(("text", "spec"), [
    # this daemon's own forms (and rust-mavlink's serial)
    ("serial:/dev/serial0:921600", ("serial", "/dev/serial0", 921600)),
    ("udpin:0.0.0.0:14540", ("udpin", "0.0.0.0", 14540)),
    ("udpout:127.0.0.1:14580", ("udpout", "127.0.0.1", 14580)),
    ("udpin:127.0.0.1:0", ("udpin", "127.0.0.1", 0)),            # the system picks a port
    # MAVSDK
    ("udp://:14540", ("udpin", "0.0.0.0", 14540)),
    ("udp://0.0.0.0:14540", ("udpin", "0.0.0.0", 14540)),
    ("udpin://0.0.0.0:14540", ("udpin", "0.0.0.0", 14540)),
    ("udpout://192.168.1.10:14580", ("udpout", "192.168.1.10", 14580)),
    ("serial:///dev/ttyAMA0:921600", ("serial", "/dev/ttyAMA0", 921600)),
    # pymavlink (udp: listens by default; a serial device takes ,BAUD)
    ("udp:0.0.0.0:14550", ("udpin", "0.0.0.0", 14550)),
    ("udpin::14540", ("udpin", "0.0.0.0", 14540)),
    ("/dev/ttyAMA0,921600", ("serial", "/dev/ttyAMA0", 921600)),
    ("udpout:px4-sim:14580", ("udpout", "px4-sim", 14580)),
    # MAVROS fcu_url
    ("/dev/ttyAMA0:921600", ("serial", "/dev/ttyAMA0", 921600)),
    ("/dev/serial/by-id/usb-Holybro_Pixhawk6C-if00:57600",
     ("serial", "/dev/serial/by-id/usb-Holybro_Pixhawk6C-if00", 57600)),
])
def test_every_form_of_the_ecosystem_is_accepted(text, spec) -> None:
    got = parse_connection(text)
    assert (got.kind, got.where, got.number) == spec
    assert parse_connection(got.canonical) == got       # the daemon's own form, same link
    assert config_from_mapping({"px4": {"connection": text}}).px4.connection == text


@pytest.mark.parametrize(("text", "why"), [
    ("/dev/ttyAMA0", "without a baud rate"),
    ("serial:///dev/ttyAMA0", "DEVICE:BAUD"),
    ("tcp://127.0.0.1:5760", "head-of-line"),
    ("tcp:127.0.0.1:5760", "head-of-line"),
    ("tcpin://0.0.0.0:5760", "head-of-line"),
    ("tcpout://127.0.0.1:5760", "head-of-line"),
    ("udp://127.0.0.1:14540", "MAVSDK 1 and sends to it"),
    ("serial_flowcontrol:///dev/ttyAMA0:921600", "flow control"),
    ("udpbcast:255.255.255.255:14550", "broadcast"),
    ("udpout::14540", "address to send to"),
    ("udpout://0.0.0.0:14540", "address to send to"),
    ("udpin:host:99999", "port '99999'"),
    ("udpout:host:0", "port '0'"),
    ("udpin:host:١٢٣", "port"),                                  # Unicode digits: not a port
    ("serial:/dev/x:fast", "baud rate 'fast'"),
    ("serial:/dev/x:0", "baud rate '0'"),
    ("serial://dev/ttyAMA0:921600", "absolute device path"),
    ("serial:/dev/tty AMA0:921600", "space or control"),
    ("serial:/dev/x\x00:921600", "space or control"),
    ("", "empty"),
    ("localhost:14540", "unknown transport"),
    ("/dev/ttyAMA0:", "baud rate ''"),
])
def test_a_refused_form_names_the_key_the_reason_and_the_accepted_forms(text, why) -> None:
    with pytest.raises(ConfigError) as info:
        config_from_mapping({"px4": {"connection": text}}, "doa.toml")
    err = info.value
    assert err.key == "px4.connection" and err.source == "doa.toml"
    assert why in err.reason and repr(text) in err.reason
    assert err.reason.endswith(f"accepted: {ACCEPTED_FORMS}")
    for form in ("serial:DEVICE:BAUD", "serial://DEVICE:BAUD", "DEVICE:BAUD", "udp://:PORT",
                 "udpin:HOST:PORT", "udpin://HOST:PORT", "udpout:HOST:PORT",
                 "udpout://HOST:PORT"):
        assert form in err.reason


def test_the_key_in_the_error_is_the_caller_s() -> None:
    with pytest.raises(ConfigError, match="--mavlink"):
        parse_connection("tcp:1.2.3.4:5", "--mavlink")


_ALPHABET = st.sampled_from(list("/:,.0123456789abudpinotserialc_ -\x00\n١") + ["://"])


@settings(max_examples=2000, deadline=None)
@given(text=st.one_of(st.text(max_size=40), st.lists(_ALPHABET, max_size=14).map("".join),
                      st.builds(lambda a, b: a + b,
                                st.sampled_from(["serial:", "serial://", "udp://", "udp:",
                                                 "udpin:", "udpin://", "udpout:", "udpout://",
                                                 "/dev/tty", "tcp:"]),
                                st.text(max_size=20))))
def test_parse_never_raises_anything_but_config_error(text) -> None:
    """Property: any string parses to a spec within bounds, or is a ConfigError."""
    try:
        spec = parse_connection(text)
    except ConfigError as exc:
        assert exc.key == "px4.connection" and ACCEPTED_FORMS in exc.reason
        return
    assert isinstance(spec, ConnectionSpec) and spec.kind in ("serial", "udpin", "udpout")
    assert spec.where and all(c.isprintable() and not c.isspace() for c in spec.where)
    low = 0 if spec.kind == "udpin" else 1
    assert low <= spec.number <= (65535 if spec.kind != "serial" else 12_000_000)


def test_mavsdk_s_listen_form_opens_a_listening_endpoint() -> None:
    """udp://:PORT listens on every interface, as MAVSDK's does (asyncio's socket)."""
    async def run() -> tuple[str, int]:
        ep = MavlinkEndpoint(parse_connection("udp://:0"), MavlinkCodec(1, 191),
                             lambda m, t: None, lambda r: None, lambda: 0)
        await ep.open()
        try:
            return ep.local_address
        finally:
            ep.close()

    host, port = asyncio.run(run())
    assert host == "0.0.0.0" and port > 0


def test_the_readme_s_connection_examples_parse_and_name_the_default() -> None:
    text = README.read_text()
    default = Config().px4.connection
    assert f'connection = "{default}"' in text or f"`{default}`" in text
    examples = set(re.findall(r"`((?:serial|udpin|udpout|udp)[:/][^`\s]*)`", text))
    examples |= set(re.findall(r"`(/dev/tty[A-Za-z0-9]+[:,]\d+)`", text))
    assert len(examples) >= 8
    for example in sorted(examples):
        if example.endswith(":") or any(w in example for w in ("HOST", "PORT", "DEVICE")):
            continue                                    # a scheme's name, a placeholder
        if example.startswith("udp://") and not example.startswith(("udp://:", "udp://0.")):
            continue                                    # the refused, ambiguous form
        parse_connection(example)
    # the TOML blocks' connection lines are accepted as written
    for block in re.findall(r"```toml\n(.*?)```", text, re.S):
        for line in block.splitlines():
            if line.strip().startswith("connection"):
                parse_connection(tomllib.loads(line)["connection"])
