"""MAVLink connection strings as the PX4 ecosystem writes them, parsed to one spec.

A drone developer brings the string their other tools use; each means here what it
means there (MAVSDK ``cpp/src/mavsdk/core/cli_arg.cpp``, pymavlink
``mavutil.mavlink_connection``, MAVROS ``libmavconn`` README):

- ``serial:/dev/serial0:921600``: this daemon's own form (rust-mavlink's too);
- ``serial:///dev/ttyAMA0:921600``: MAVSDK;
- ``/dev/ttyAMA0:921600``: MAVROS (``fcu_url``);
- ``/dev/ttyAMA0,921600``: pymavlink;
- ``udpin:0.0.0.0:14540`` (pymavlink, this daemon) and ``udpin://0.0.0.0:14540``
  (MAVSDK 2): listen;
- ``udp://:14540`` or ``udp://0.0.0.0:14540`` (MAVSDK, every version): listen;
- ``udp:0.0.0.0:14540`` (pymavlink, whose default direction is in): listen;
- ``udpout:127.0.0.1:14580`` (pymavlink, this daemon) and
  ``udpout://127.0.0.1:14580`` (MAVSDK 2): send to that address.

A listen with an empty host (``udp://:14540``, ``udpin::14540``) listens on every
interface (``0.0.0.0``); port 0 lets the system pick one (tests). Refused, each with
its reason and the accepted forms:

- a device path without a baud rate: the tools disagree on the default (pymavlink
  opens 115200, MAVROS 57600, MAVSDK refuses), and a wrong rate is a silent link of
  garbage, so the rate is always written (PX4's TELEM2 default, SER_TEL2_BAUD, is
  921600);
- ``udp://HOST:PORT`` with a host other than empty or 0.0.0.0: MAVSDK 1 listened on
  HOST, MAVSDK 2 and later send to it; write ``udpin`` or ``udpout``;
- TCP (``tcp``, ``tcpin``, ``tcpout``): a lost segment holds every later setpoint
  behind it until it is resent (head-of-line blocking), so a 200 Hz setpoint stream
  is never carried over TCP here; PX4 and mavlink-router speak UDP;
- ``serial_flowcontrol://`` (RTS/CTS): the port is opened without flow control;
- broadcast, multicast, websocket and file forms: not a link to one vehicle.
"""

from __future__ import annotations

from dataclasses import dataclass

from doa_daemon.errors import ConfigError

__all__ = ["ACCEPTED_FORMS", "ConnectionSpec", "MAX_SERIAL_BAUD", "parse_connection"]

#: the highest baud rate accepted (PX4 serial ports go to 3 Mbit/s; FTDI and CP210x
#: bridges to 12); a larger number is a typing error, not a rate
MAX_SERIAL_BAUD = 12_000_000
MAX_PORT = 65535
LISTEN_ALL = "0.0.0.0"

ACCEPTED_FORMS = ("serial:DEVICE:BAUD, serial://DEVICE:BAUD, DEVICE:BAUD or DEVICE,BAUD "
                  "(DEVICE an absolute path); udpin:HOST:PORT, udpin://HOST:PORT, "
                  "udp:HOST:PORT or udp://:PORT (listen); udpout:HOST:PORT or "
                  "udpout://HOST:PORT (send to)")

# scheme -> kind, longer schemes first ("serial://" before "serial:"). "udp-mavsdk" is
# MAVSDK's deprecated udp://, whose direction depends on the host.
_SCHEMES = {
    "serial://": "serial", "serial:": "serial",
    "udpin://": "udpin", "udpin:": "udpin",
    "udpout://": "udpout", "udpout:": "udpout",
    "udp://": "udp-mavsdk", "udp:": "udpin",
}
_REFUSED = {
    "tcp": "TCP holds every setpoint behind a lost segment (head-of-line blocking): "
           "use UDP or a serial port",
    "tcpin": "TCP holds every setpoint behind a lost segment (head-of-line blocking): "
             "use UDP or a serial port",
    "tcpout": "TCP holds every setpoint behind a lost segment (head-of-line blocking): "
              "use UDP or a serial port",
    "serial_flowcontrol": "the serial port is opened without RTS/CTS flow control: "
                          "use serial:// (and a link without flow control)",
    "udpbcast": "broadcast is no link to one vehicle",
    "mcast": "multicast is no link to one vehicle",
    "ws": "websocket is not a transport of this daemon",
    "wss": "websocket is not a transport of this daemon",
    "wsserver": "websocket is not a transport of this daemon",
    "uds": "a unix-domain socket is not a transport of this daemon",
    "unix": "a unix-domain socket is not a transport of this daemon",
    "raw": "MAVSDK's raw:// has no transport",
    "file": "a file is no vehicle (replay it with --replay)",
}


@dataclass(frozen=True)
class ConnectionSpec:
    """A parsed MAVLink connection string (see :func:`parse_connection`)."""

    kind: str            # "serial" | "udpin" | "udpout"
    where: str           # device path or host
    number: int          # baud rate or UDP port

    @property
    def canonical(self) -> str:
        """The same link in this daemon's own form (``serial:``, ``udpin:``, ``udpout:``)."""
        return f"{self.kind}:{self.where}:{self.number}"


def _clean(text: str) -> bool:
    """No control character (a NUL cannot reach open(), a newline is a paste error)."""
    return all(ch.isprintable() and not ch.isspace() for ch in text)


def _number(digits: str) -> int | None:
    """A decimal number of ASCII digits only (int() would take '١', ' 7' and '1_0')."""
    if not digits or not digits.isascii() or not digits.isdigit() or len(digits) > 9:
        return None
    return int(digits)


def parse_connection(text: str, key: str = "px4.connection",
                     source: str = "<config>") -> ConnectionSpec:
    """Parse a connection string in any of the forms the module lists.

    Raises :class:`ConfigError` naming ``key``, the reason and the accepted forms;
    never anything else, whatever the string.
    """
    def refuse(why: str) -> ConfigError:
        return ConfigError(source, key, f"{text!r}: {why}; accepted: {ACCEPTED_FORMS}")

    if not isinstance(text, str):
        raise refuse("not a string")
    if not text or not _clean(text):
        raise refuse("empty or with a space or control character")
    if text.startswith("/"):                   # MAVROS /dev/x:BAUD, pymavlink /dev/x,BAUD
        for sep in (",", ":"):
            device, found, baud = text.rpartition(sep)
            if found and device:
                return _serial(device, baud, refuse)
        raise refuse("a device without a baud rate (tools disagree on the default: "
                     "pymavlink 115200, MAVROS 57600); write DEVICE:BAUD, e.g. "
                     f"{text}:921600")
    scheme = next((s for s in _SCHEMES if text.startswith(s)), None)
    if scheme is None:
        name = text.partition(":")[0]
        reason = _REFUSED.get(name)
        if reason is not None:
            raise refuse(reason)
        raise refuse(f"unknown transport {name!r}" if ":" in text
                     else "no transport (serial, udpin, udpout)")
    kind, rest = _SCHEMES[scheme], text[len(scheme):]
    if kind == "serial":
        device, found, baud = rest.rpartition(":")
        if not found or not device:
            raise refuse("a serial link is DEVICE:BAUD")
        if scheme == "serial://" and not device.startswith("/"):
            raise refuse("serial:// wants an absolute device path (serial:///dev/ttyAMA0:921600)")
        return _serial(device, baud, refuse)
    host, found, port_text = rest.rpartition(":")
    if not found:
        raise refuse("a UDP link is HOST:PORT")
    if kind == "udp-mavsdk":
        if host not in ("", LISTEN_ALL):
            raise refuse(f"udp://{host}:... listened on {host} in MAVSDK 1 and sends to it "
                         "in MAVSDK 2: write udpin:// (listen) or udpout:// (send to)")
        kind = "udpin"
    port = _number(port_text)
    low = 0 if kind == "udpin" else 1
    if port is None or not low <= port <= MAX_PORT:
        raise refuse(f"port {port_text!r} is not a number from {low} to {MAX_PORT}")
    if kind == "udpin":
        return ConnectionSpec("udpin", host or LISTEN_ALL, port)
    if host in ("", LISTEN_ALL):
        raise refuse("udpout needs the address to send to (0.0.0.0 is no destination)")
    return ConnectionSpec("udpout", host, port)


def _serial(device: str, baud_text: str, refuse) -> ConnectionSpec:
    baud = _number(baud_text)
    if baud is None or not 1 <= baud <= MAX_SERIAL_BAUD:
        raise refuse(f"baud rate {baud_text!r} is not a number from 1 to {MAX_SERIAL_BAUD}")
    return ConnectionSpec("serial", device, baud)
