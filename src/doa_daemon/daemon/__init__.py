"""The service: one asyncio event loop between the radar's data UART and PX4.

Start-up (``READY=1`` to systemd only at the end):

1. the configuration is loaded and validated (the CLI did it);
2. every Numba kernel is warmed up (compiled, or loaded from the on-disk cache);
3. optionally the radar is configured over its CLI port (``radar.configure_on_start``);
4. the data port is opened with pyserial at ``radar.data_baud`` and its file
   descriptor registered with the loop: no reader thread. Each readable event reads
   what the kernel has, feeds the streaming parser, and every frame completed by
   those bytes runs detection -> tracker -> trigger -> ACBF -> projection at once,
   in the same callback; an evasive setpoint goes out before the callback returns;
5. the MAVLink link opens; a 200 Hz timer on absolute deadlines streams the nominal
   setpoint (position) or re-sends the evasive one (acceleration), sends our
   HEARTBEAT at 1 Hz and the latency histograms once a second.

Faults never end the process: a vanished serial port is reopened with exponential
backoff; a silent radar makes the tracks coast and expire and raises one warning;
a vehicle whose heartbeat stops (``px4.heartbeat_timeout_s``) gets no evasive
output until it is back; each such transition is logged once.

Safety: what the stream carries when PX4 is not in OFFBOARD, not
armed, or a manoeuvre's decisions go stale is decided by
:class:`~doa_daemon.px4.offboard.OffboardPolicy`; every outgoing setpoint passes
the :class:`~doa_daemon.px4.guard.SetpointGuard`; recording failures disable the
recording, never the stream; SIGTERM, SIGINT and SIGHUP all end the process in
order with a position hold as the last setpoint (SIGUSR1 re-arms OFFBOARD
requests after the pilot or a failsafe ended them).

The package, by concern: :mod:`.service` (the loop, its tick, the life cycle: the
:class:`Daemon`), :mod:`.radar_port` (the radar's UART and the health of its frames),
:mod:`.vehicle_link` (the MAVLink link, what PX4 says, the mode policy's events, the
relay and OBSTACLE_DISTANCE), :mod:`.reporting` (telemetry, the latency line, the
recordings) and :mod:`.faults` (what keeps the loop alive).
"""

from doa_daemon.daemon.faults import GcWatch
from doa_daemon.daemon.radar_port import RadarPort
from doa_daemon.daemon.service import Daemon, run_service
from doa_daemon.logs import configure_logging

__all__ = ["Daemon", "GcWatch", "RadarPort", "configure_logging", "run_service"]
