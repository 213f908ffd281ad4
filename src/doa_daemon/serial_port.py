"""A serial device read by the event loop: pyserial configures it, the loop reads its fd.

Both UARTs of the system (the radar's data port, the PX4 link) work the same way:
pyserial opens and configures the device (baud, raw 8N1, exclusive), then its file
descriptor is put in non-blocking mode and registered as a loop reader. Each
readable event reads what the kernel holds and hands it on with its receive time;
end of file or a read error (EIO when a USB radar is unplugged or a pty closed) is
reported once through ``on_fail`` after the port is closed. Writes never block: a
full kernel buffer is reported to the caller, who counts it.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
from collections.abc import Callable

__all__ = ["LoopSerial"]


class LoopSerial:
    def __init__(self, device: str, baud: int, on_data: Callable[[bytes, int], None],
                 on_fail: Callable[[str], None], clock_ns: Callable[[], int],
                 read_size: int = 1 << 16) -> None:
        self.device = device
        self.baud = baud
        self._on_data = on_data
        self._on_fail = on_fail
        self._clock_ns = clock_ns
        self._read_size = read_size
        self._serial = None
        self._fd: int | None = None
        self._loop: asyncio.AbstractEventLoop | None = None

    @property
    def is_open(self) -> bool:
        return self._fd is not None

    def open(self, loop: asyncio.AbstractEventLoop) -> None:
        """Open and register; raises OSError naming the device when it cannot."""
        import serial  # pyserial

        try:
            self._serial = serial.Serial(self.device, self.baud, timeout=0, write_timeout=0,
                                         exclusive=True)
        except (OSError, ValueError, serial.SerialException) as exc:
            raise OSError(f"{self.device}: {exc}") from None
        self._loop = loop
        self._fd = self._serial.fileno()
        os.set_blocking(self._fd, False)
        loop.add_reader(self._fd, self._readable)

    def _readable(self) -> None:
        try:
            data = os.read(self._fd, self._read_size)
        except BlockingIOError:
            return
        except OSError as exc:
            self._fail(f"read: {exc.strerror or exc}")
            return
        if not data:
            self._fail("end of file")
            return
        self._on_data(data, self._clock_ns())

    def write(self, buf: bytes) -> int:
        """Write without blocking; the bytes written (0: the kernel buffer is full).

        A failing device is closed and reported through ``on_fail``; returns 0 then.
        """
        if self._fd is None:
            return 0
        try:
            return os.write(self._fd, buf)
        except BlockingIOError:
            return 0
        except OSError as exc:
            self._fail(f"write: {exc.strerror or exc}")
            return 0

    def _fail(self, reason: str) -> None:
        self.close()
        self._on_fail(reason)

    def close(self) -> None:
        if self._fd is not None and self._loop is not None:
            self._loop.remove_reader(self._fd)
        self._fd = None
        if self._serial is not None:
            with contextlib.suppress(OSError):
                self._serial.close()
            self._serial = None
