"""Hardware stand-ins for running the real daemon process end to end.

- the vehicle is PX4's one stand-in, :class:`~doa_daemon.sim.sitl.SimPx4`, flying, or
  holding a pose it is told (:class:`~doa_daemon.sim.sitl.FakeVehicle`);
- :class:`UdpPeer` is what both are on the wire: a MAVLink peer on UDP loopback, and
  :func:`receive_stamped` a datagram with its *kernel* receive time
  (SO_TIMESTAMPNS, CLOCK_REALTIME), so a latency measurement does not include this
  process's own scheduling delay.
- :class:`RadarPty` is the radar's data UART: a pseudo-terminal behind a stable
  symlink (the daemon opens the link, so a "replugged" radar is a new pty behind the
  same name). A pty moves bytes instantly, so :meth:`RadarPty.write_paced` paces
  them at the configured baud (10 bits per byte, 8N1) and returns the CLOCK_REALTIME
  time at which the frame's last byte was written, read just *before* the final
  write (the reader may preempt the writer as soon as the bytes are in). For
  latency measurements :meth:`RadarPty.play` writes a frame schedule from a
  process of its own (``sim/pty_writer.py``, started with fork+exec and the pty's
  fd): a thread would share the GIL with the vehicle's threads, which can delay
  it between its timestamp and its write.

The vehicle runs in threads of the test or benchmark process; the daemon is a
subprocess.
"""

from __future__ import annotations

import os
import socket
import struct
import threading
import time
from dataclasses import dataclass

from doa_daemon.px4.link import mavlink
from doa_daemon.sim.pty_writer import encode_schedule, write_frame

__all__ = ["DaemonProcess", "FakeRadarCli", "PtyPlayback", "RadarPty", "ReceivedMessage",
           "UdpPeer", "cli_done", "free_udp_port", "receive_stamped"]

_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class ReceivedMessage:
    t_realtime_ns: int
    msg: mavlink.MAVLink_message


def receive_stamped(sock: socket.socket, size: int = 4096) -> tuple[bytes, int]:
    """One datagram and its kernel receive time (ns, CLOCK_REALTIME; the time of the
    call where the kernel gives none). ``sock`` has SO_TIMESTAMPNS set."""
    data, anc, _flags, _addr = sock.recvmsg(size, socket.CMSG_SPACE(16))
    t_ns = time.time_ns()
    for level, kind, payload in anc:
        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS:
            sec, nsec = struct.unpack("qq", payload[:16])
            t_ns = sec * 1_000_000_000 + nsec
    return data, t_ns


class UdpPeer:
    """A MAVLink peer of the daemon on UDP loopback whose loops run in ``_threads``.

    Subclasses set ``sock``, ``codec``, ``daemon_addr``, ``_stop`` and ``_threads``.
    """

    def start(self):
        for t in self._threads:
            t.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2)
        self.sock.close()

    def _send(self, msg) -> None:
        try:
            self.sock.sendto(self.codec.encode(msg), self.daemon_addr)
        except OSError:
            pass  # the daemon is not listening (yet, or any more)


class RadarPty:
    """The radar's data port as a pty behind ``link`` (a path the daemon opens)."""

    def __init__(self, link: str, baud: int) -> None:
        self.link = link
        self.baud = baud
        self.master: int | None = None
        self._slave: int | None = None
        self.bytes_dropped = 0  # written while nobody read the pty (a UART overrun)

    def plug(self) -> None:
        """Create a fresh pty and point the link at it."""
        self.master, self._slave = os.openpty()
        os.set_blocking(self.master, False)
        tmp = self.link + ".tmp"
        if os.path.lexists(tmp):
            os.unlink(tmp)
        os.symlink(os.ttyname(self._slave), tmp)
        os.replace(tmp, self.link)
        # The daemon opens its own descriptor; ours only keeps the pty alive until then.
        os.close(self._slave)
        self._slave = None

    def unplug(self) -> None:
        """The radar vanishes: the daemon's reads fail with EIO."""
        if self.master is not None:
            os.close(self.master)
            self.master = None

    def write_paced(self, data: bytes) -> int:
        """Write ``data`` at the baud rate from this thread; the realtime of the last byte."""
        t_last, dropped = write_frame(self.master, data, self.baud)
        self.bytes_dropped += dropped
        return t_last

    def play(self, frames: list[tuple[float, bytes]]) -> PtyPlayback:
        """Write ``frames`` ((t_s, bytes), t_s from the writer's start) from a process."""
        return PtyPlayback(self, frames)


class PtyPlayback:
    """A frame schedule written by ``sim/pty_writer.py`` in a process of its own;
    :meth:`result` gives, per frame, the CLOCK_REALTIME ns of its last byte."""

    def __init__(self, pty: RadarPty, frames: list[tuple[float, bytes]]) -> None:
        import subprocess
        import sys

        self._pty = pty
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "doa_daemon.sim.pty_writer", str(pty.master), str(pty.baud)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, pass_fds=(pty.master,))
        self._proc.stdin.write(encode_schedule(frames))
        self._proc.stdin.close()

    def result(self) -> list[int]:
        # Read to EOF first (a full pipe would stall the writer), then reap it. Its
        # writes never block, so it always finishes its schedule.
        out = self._proc.stdout.read()
        self._proc.stdout.close()
        if self._proc.wait() != 0:
            raise RuntimeError(f"the pty writer failed (exit {self._proc.returncode})")
        times = []
        for line in out.decode().splitlines():
            t_last, dropped = line.split()
            times.append(int(t_last))
            self._pty.bytes_dropped += int(dropped)
        return times


class DaemonProcess:
    """The real ``doa-daemon`` service as a subprocess, with its JSON log collected.

    ``overrides`` are TOML sections (dicts) merged over a test configuration that
    points the radar data port at ``radar_link`` and PX4 at ``udpin:127.0.0.1:PORT``;
    ``args`` follow on the command line (``--record FILE.mcap``, say).
    """

    def __init__(self, workdir: str, radar_link: str, *, baud: int = 3_125_000,
                 overrides: dict | None = None, prefix: tuple[str, ...] = (),
                 env: dict[str, str] | None = None, args: tuple[str, ...] = ()) -> None:
        import subprocess
        import sys

        from doa_daemon.config import config_from_mapping, to_toml

        self.port = free_udp_port()
        sections: dict = {"radar": {"data_port": radar_link, "data_baud": baud},
                          "px4": {"connection": f"udpin:127.0.0.1:{self.port}"}}
        for name, values in (overrides or {}).items():
            sections.setdefault(name, {}).update(values)
        self.config = config_from_mapping(sections, "<hil>")
        self.config_path = os.path.join(workdir, "doa.toml")
        with open(self.config_path, "w") as f:
            f.write(to_toml(self.config))
        self.lines: list[dict] = []
        self.raw_lines: list[str] = []
        # The daemon busy-polls a core: if the test process dies (killed, Ctrl-C,
        # a broken pipe) before its teardown, the daemon must die with it.
        import shutil

        orphan_guard = (("setpriv", "--pdeathsig", "TERM") if shutil.which("setpriv")
                        else ())
        self.proc = subprocess.Popen(
            [*orphan_guard, *prefix, sys.executable, "-m", "doa_daemon", "--config",
             self.config_path, *args],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            env={**os.environ, **(env or {})})
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        import json

        for line in self.proc.stdout:
            self.raw_lines.append(line)
            try:
                record = json.loads(line)
            except ValueError:
                continue
            if isinstance(record, dict):
                self.lines.append(record)

    def events(self, name: str) -> list[dict]:
        return [r for r in list(self.lines) if r.get("event") == name]

    def wait_for(self, name: str, timeout_s: float, count: int = 1) -> list[dict]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            found = self.events(name)
            if len(found) >= count:
                return found
            if self.proc.poll() is not None:
                break
            time.sleep(0.02)
        tail = "".join(self.raw_lines[-20:])
        raise TimeoutError(f"no {count} x {name!r} within {timeout_s} s "
                           f"(exit {self.proc.poll()}); log tail:\n{tail}")

    def stop(self, timeout_s: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout_s)
            except Exception:  # noqa: BLE001 - a daemon that ignores SIGTERM is killed
                self.proc.kill()
                self.proc.wait(5)
        self._reader.join(timeout=5)
        return self.proc.returncode


# ------------------------------------------------------------------ the CLI port
def cli_done(line: str) -> bytes:
    """What TI's demo CLI answers to an accepted line: echo, ``Done``, the prompt."""
    from doa_daemon.radar_cli import CLI_PROMPT

    return line.encode() + b"\r\nDone\r\n" + CLI_PROMPT.encode()


class FakeRadarCli:
    """A TI demo CLI on a pseudo-terminal: echoes each line, answers per ``script``.

    ``script(line)`` returns the bytes to answer (one chunk, or a list of chunks sent
    2 ms apart) or None for silence; ``received`` keeps every line in order.
    """

    def __init__(self, script=cli_done, banner: bytes = b"") -> None:
        import tty

        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)
        self.script = script
        self.received: list[str] = []
        self._stop = threading.Event()
        if banner:
            os.write(self.master, banner)
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        import select

        pending = b""
        while not self._stop.is_set():
            ready, _, _ = select.select([self.master], [], [], 0.01)
            if not ready:
                continue
            try:
                pending += os.read(self.master, 4096)
            except OSError:
                return
            while b"\n" in pending:
                raw, pending = pending.split(b"\n", 1)
                line = raw.decode("ascii").strip()
                self.received.append(line)
                reply = self.script(line)
                for chunk in [reply] if isinstance(reply, bytes) else reply or []:
                    os.write(self.master, chunk)
                    if isinstance(reply, list):
                        time.sleep(0.002)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        os.close(self.master)
        os.close(self.slave)
