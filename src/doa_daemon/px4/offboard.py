"""Who is in control, and what the setpoint stream carries in each case.

PX4 acts on our setpoints only while it is armed and in OFFBOARD, but it enters
OFFBOARD only while setpoints are already streaming (../notes/px4-offboard.md),
so the 200 Hz stream never stops; what it carries is decided here, each tick,
from the vehicle's state (pure logic: no I/O, time passed in):

==========================================  ===========================================
situation                                   the stream carries
==========================================  ===========================================
no ego sample yet                           nothing (there is no position to hold)
not in control: disarmed, not in OFFBOARD,  ``TRACK``: a position hold at the vehicle's
or no heartbeat for heartbeat_timeout_s     current position and heading, renewed every
                                            tick. No evasive acceleration, ever. If the
                                            pilot (or anyone) switches to OFFBOARD, PX4
                                            holds where the vehicle is.
control regained (OFFBOARD and armed        the nominal path is re-anchored at the
again)                                      vehicle's position then (``REANCHOR``): it
                                            never flies back to where the vehicle was
                                            before the pilot moved it
a manoeuvre in force, its decision at most  ``EVASIVE``: the acceleration again
px4.evasive_timeout_s old and ego fresh
a manoeuvre in force but its decision is    ``REANCHOR`` once, then the nominal: a hold
older (radar silent, frames stalled) or     where the vehicle is. A stale evasive
the ego state stale                         acceleration is never repeated, and the hold
                                            does not pull back towards the threat
otherwise                                   ``NOMINAL``: the nominal path
==========================================  ===========================================

Mode requests (``px4.allow_mode_switch``): OFFBOARD is requested only while the
link is up, the vehicle is armed and not in OFFBOARD, and only until the pilot or
a failsafe shows a mode of its own: any change to a mode other than OFFBOARD (the
pilot selecting HOLD or POSCTL, a failsafe to ALTCTL, AUTO_LAND or RTL) ends the
requests until the process restarts or the feature is re-armed explicitly
(:meth:`OffboardPolicy.rearm_mode_requests`; the service does it on SIGUSR1).
A mode the daemon did not ask for is the pilot's or a failsafe's choice, and it
is never overridden.
"""

from __future__ import annotations

from doa_daemon.config import Px4Config
from doa_daemon.px4.vehicle import VehicleStatus

__all__ = ["EVASIVE", "NOMINAL", "NOTHING", "REANCHOR", "TRACK", "OffboardPolicy"]

NOTHING, TRACK, REANCHOR, EVASIVE, NOMINAL = "nothing", "track", "reanchor", "evasive", "nominal"


class OffboardPolicy:
    """Decides the stream's content per tick and whether OFFBOARD may be requested."""

    def __init__(self, cfg: Px4Config) -> None:
        self.cfg = cfg
        self.mode_requests_enabled = cfg.allow_mode_switch
        self.in_control = False
        self.left_by: int | None = None     # the custom mode that ended mode requests
        self._seen_mode: int | None = None
        self._held_stamp_ns: int | None = None  # the stale decision already re-anchored for
        self._evasive_timeout_ns = int(cfg.evasive_timeout_s * 1e9)

    # -- the vehicle's state ------------------------------------------------------------
    def observe(self, status: VehicleStatus) -> list[str]:
        """Update from the vehicle's status; the transitions, for the caller to log:
        "control_gained", "control_lost", "mode_requests_ended"."""
        events = []
        if status.heartbeats:
            mode = status.custom_mode
            if (self._seen_mode is not None and mode != self._seen_mode
                    and not status.offboard and self.mode_requests_enabled):
                self.mode_requests_enabled = False
                self.left_by = mode
                events.append("mode_requests_ended")
            self._seen_mode = mode
        in_control = status.link_up and status.armed and status.offboard
        if in_control != self.in_control:
            self.in_control = in_control
            events.append("control_gained" if in_control else "control_lost")
        return events

    def rearm_mode_requests(self) -> bool:
        """Allow OFFBOARD requests again (only where px4.allow_mode_switch is set)."""
        self.mode_requests_enabled = self.cfg.allow_mode_switch
        self.left_by = None
        return self.mode_requests_enabled

    def may_request_offboard(self, status: VehicleStatus) -> bool:
        return (self.mode_requests_enabled and status.link_up and status.armed
                and not status.offboard)

    # -- the stream ---------------------------------------------------------------------
    def select(self, now_ns: int, *, ego_known: bool, ego_fresh: bool,
               evasive_active: bool, evasive_stamp_ns: int) -> str:
        """What this tick sends (see the module's table)."""
        if not ego_known:
            return NOTHING
        if not self.in_control:
            self._held_stamp_ns = None
            return TRACK
        if evasive_active:
            if ego_fresh and now_ns - evasive_stamp_ns <= self._evasive_timeout_ns:
                self._held_stamp_ns = None
                return EVASIVE
            if self._held_stamp_ns != evasive_stamp_ns:
                self._held_stamp_ns = evasive_stamp_ns
                return REANCHOR
        return NOMINAL

    def evasive_allowed(self, *, ego_fresh: bool) -> bool:
        """May a new evasive acceleration (from the frame path) go out now?"""
        return self.in_control and ego_fresh
