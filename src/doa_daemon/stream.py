"""What the companion sends PX4, and when: the setpoint stream and the evasive command.

The 200 Hz stream never stops (PX4 enters OFFBOARD only while setpoints stream); each
tick it carries what the offboard policy (:mod:`doa_daemon.px4.offboard`) decides from
the vehicle's state: nothing, a position hold where the vehicle is, the evasive
acceleration again, or the nominal path (re-anchored where the vehicle is when a
manoeuvre's decision went stale). Between ticks, a new evasive command leaves at once
(:meth:`SetpointStream.evasive`, the core's command sink), if the policy allows
evasive output (link up, in control, ego state fresh).

:class:`SetpointStream` is that logic and nothing else: no sockets, no clock (time is
passed in). The service wires it to its MAVLink endpoint, the virtual-clock simulation
(:mod:`doa_daemon.sim.engine`) to its PX4 stand-in, through a
:class:`SetpointOutput`, so that both fly the same stream.

With a relay (``px4.nominal = "relay"``, :mod:`doa_daemon.px4.relay`) the user's
offboard application streams the setpoints while it is in charge (it streams, and
no manoeuvre is in force): a tick that would carry the nominal or a position hold
then carries nothing of ours (``RELAYED``), so that PX4 gets one stream, the
application's. The evasive acceleration, a stale manoeuvre's hold and the last hold
of an orderly exit are always ours.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from doa_daemon.config import Px4Config
from doa_daemon.core import Core
from doa_daemon.px4.nominal import yaw_from_quaternion
from doa_daemon.px4.offboard import EVASIVE, NOMINAL, NOTHING, REANCHOR, TRACK, OffboardPolicy
from doa_daemon.px4.vehicle import VehicleMonitor

__all__ = ["RELAYED", "RelayControl", "SetpointOutput", "SetpointStream"]

#: the tick's choice while the relayed application is in charge: nothing of ours
RELAYED = "relayed"


class RelayControl(Protocol):
    """Whether the relayed offboard application streams the setpoints now."""

    def in_charge(self, now_ns: int) -> bool:
        """True: the application's setpoints are PX4's (fresh, no manoeuvre)."""


class SetpointOutput(Protocol):
    """Where the setpoints go (``ready``: there is somewhere to send them now); each
    method returns whether its setpoint went out."""

    ready: bool

    def acceleration(self, accel_ned_mps2: np.ndarray, stamp_ns: int) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED, acceleration only, stamped ``stamp_ns``."""

    def position(self, pos_ned_m: np.ndarray, yaw_rad: float, stamp_ns: int) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED, position and yaw only."""


class SetpointStream:
    """The stream's content per tick, and the evasive command at once (module docstring).

    ``out`` None, or not ``ready``: nothing is sent (no link); the decisions are made
    all the same.
    Counts what it sent (``setpoints_sent``), evasive commands the policy suppressed
    (``evasive_suppressed``) and stale decisions re-anchored (``evasive_stale``).
    """

    def __init__(self, cfg: Px4Config, core: Core, monitor: VehicleMonitor,
                 policy: OffboardPolicy, out: SetpointOutput | None = None,
                 relay: RelayControl | None = None) -> None:
        self.cfg = cfg
        self.relay = relay
        self.core = core
        self.monitor = monitor
        self.policy = policy
        self.out = out
        self.setpoints_sent = 0
        self.evasive_suppressed = 0
        self.evasive_stale = 0

    def evasive_allowed(self, now_ns: int) -> bool:
        """Evasive output may go out: a link, a vehicle in control, a fresh ego state."""
        return (self._ready and self.monitor.status.link_up
                and self.policy.evasive_allowed(ego_fresh=self.monitor.ego_fresh(now_ns)))

    def evasive(self, accel_ned_mps2: np.ndarray, stamp_ns: int, now_ns: int) -> bool:
        """A new evasive command, at once when allowed (else counted)."""
        if not self.evasive_allowed(now_ns):
            self.evasive_suppressed += 1
            return False
        return self._acceleration(accel_ned_mps2, stamp_ns)

    def tick(self, now_ns: int, deadline_ns: int) -> str:
        """This tick's setpoint, as the offboard policy decides; returns its choice."""
        core = self.core
        choice = self.policy.select(now_ns, ego_known=core.ego.known,
                                    ego_fresh=self.monitor.ego_fresh(now_ns),
                                    evasive_active=core.evasive_active,
                                    evasive_stamp_ns=core.evasive_stamp_ns)
        if choice == NOTHING:
            return choice
        if choice in (TRACK, NOMINAL) and self.relay is not None and self.relay.in_charge(now_ns):
            return RELAYED
        if choice == TRACK:
            self.track_hold(deadline_ns)
        elif choice == EVASIVE:
            self._acceleration(core.evasive_accel, core.evasive_stamp_ns)
        else:
            if choice == REANCHOR:
                self.evasive_stale += 1
                core.anchor(now_ns)
            self.nominal(now_ns, deadline_ns)
        return choice

    def track_hold(self, t_ns: int) -> None:
        """A position hold at the vehicle's current position and heading."""
        ego = self.core.ego
        if not (self._ready and ego.known):
            return
        self.setpoints_sent += self.out.position(ego.pos_ned_m,
                                                 yaw_from_quaternion(ego.q_ned_from_body),
                                                 t_ns)

    def nominal(self, now_ns: int, stamp_ns: int | None = None) -> None:
        """The nominal path's setpoint at ``now_ns`` (anchored first where the vehicle
        is, once its ego state is fresh)."""
        if not self._ready:
            return
        core = self.core
        if not core.nominal.anchored:
            if not self.monitor.ego_fresh(now_ns):
                return  # nowhere to hold yet
            core.anchor(now_ns)
        core.nominal.setpoint_at(now_ns * 1e-9)
        self.setpoints_sent += self.out.position(core.nominal.pos_sp_ned_m,
                                                 core.nominal.yaw_sp_rad,
                                                 now_ns if stamp_ns is None else stamp_ns)

    def final_hold(self, now_ns: int) -> None:
        """The last setpoint of an orderly exit: a hold where the vehicle is."""
        self.core.evasive_active = False
        if self.core.ego.known:
            self.track_hold(now_ns)
        else:
            self.nominal(now_ns)

    @property
    def _ready(self) -> bool:
        return self.out is not None and self.out.ready

    def _acceleration(self, accel_ned_mps2: np.ndarray, stamp_ns: int) -> bool:
        sent = self.out.acceleration(accel_ned_mps2, stamp_ns)
        self.setpoints_sent += sent
        return sent
