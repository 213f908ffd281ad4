"""sd_notify: datagrams on $NOTIFY_SOCKET, watchdog interval from the environment."""

from __future__ import annotations

import os
import socket

from doa_daemon.sdnotify import Notifier


def test_messages_reach_the_socket(tmp_path) -> None:
    path = str(tmp_path / "notify.sock")
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(path)
    n = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000",
                  "WATCHDOG_PID": str(os.getpid())})
    assert n.enabled and n.watchdog_interval_ns == 2_000_000_000
    assert n.ready(status="running") and n.watchdog()
    assert server.recv(100) == b"READY=1\nSTATUS=running"
    assert server.recv(100) == b"WATCHDOG=1"
    server.close()


def test_abstract_socket_and_other_pid() -> None:
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind("\0doa-test-notify")
    n = Notifier({"NOTIFY_SOCKET": "@doa-test-notify", "WATCHDOG_USEC": "5",
                  "WATCHDOG_PID": "1"})
    assert n.watchdog_interval_ns == 0  # the watchdog is for another process
    assert n.stopping() and server.recv(100) == b"STOPPING=1"
    server.close()


def test_outside_systemd_everything_is_a_no_op() -> None:
    n = Notifier({})
    assert not n.enabled and not n.ready() and n.watchdog_interval_ns == 0
