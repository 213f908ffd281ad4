"""The barrier's arrays: its parameters q, its manoeuvre state, its threat memory, its output.

One flat float64 array each, indexed by the constants below, so that the kernel
takes plain arrays (docs/architecture.md, "Rules"); the owner
(:class:`~doa_daemon.pipeline.avoidance.avoider.Avoider`) fills q once from the
configuration.
"""

from __future__ import annotations

__all__ = [
    "BK_DUPLICATES",
    "BK_ENDED",
    "BK_HELD",
    "BK_HOLD_MAX",
    "BK_MANOEUVRES",
    "BK_PASSING_BEHIND",
    "BK_PREDICTED",
    "BK_REIDENTIFIED",
    "BK_TRIGGERS",
    "BK_VOLUME_BOUND",
    "BK_SIDE_HEDGED",
    "BK_VOLUME_SIDE",
    "M_COLS",
    "M_ENV",
    "M_ID",
    "M_N",
    "M_POS",
    "M_SLOT",
    "M_T",
    "M_T_PASS",
    "M_T_SEEN",
    "M_USED",
    "M_VEL",
    "N_BCOUNTERS",
    "N_OUT",
    "N_QPARAMS",
    "N_STATE",
    "O_ACTIVE",
    "O_D_T",
    "O_ESCAPE",
    "O_OBSTACLE_ROWS",
    "O_PREDICTED",
    "O_ROWS",
    "O_THREATS",
    "O_THREAT_ID",
    "O_TRIGGERED",
    "O_VOLUME",
    "O_VREL_T",
    "O_WIDEN",
    "Q_ALPHA_TOTAL",
    "Q_AUTHORITY",
    "Q_A_LAT",
    "Q_A_MAX",
    "Q_BRAKE_GAIN",
    "Q_C_ALPHA",
    "Q_D_CL",
    "Q_H",
    "Q_HOLD_MAX",
    "Q_HOLD_MIN",
    "Q_LATERAL",
    "Q_MARGIN",
    "Q_MAX_COAST",
    "Q_PASS_MARGIN",
    "Q_REID_GATE",
    "Q_REST_SPEED",
    "Q_RETREAT_MAX",
    "Q_RETURN_GAIN",
    "Q_R_EGO",
    "Q_BRAKE_WHEN_CLEAR",
    "Q_R_SUM",
    "Q_SIDE_GAP",
    "Q_SIDE_SIGMA",
    "Q_SPEED_GAIN",
    "Q_T_ACT",
    "Q_VOLUME",
    "Q_VOL_GAIN",
    "Q_VOL_MAX",
    "Q_VOL_MIN",
    "Q_V_MAX",
    "Q_W_THETA",
    "ROW_BOX",
    "ROW_SPEED",
    "S_ACTIVE",
    "S_D_T",
    "S_ESCAPE",
    "S_THREAT_ID",
    "S_T_START",
    "S_VREL_T",
    "S_V_START",
    "TINY",
]

# parameter vector
Q_R_SUM = 0
Q_D_CL = 1
Q_A_MAX = 2
Q_V_MAX = 3
Q_ALPHA_TOTAL = 4
Q_C_ALPHA = 5
Q_W_THETA = 6
Q_H = 7
Q_T_ACT = 8
Q_HOLD_MIN = 9
Q_HOLD_MAX = 10
Q_LATERAL = 11
Q_SPEED_GAIN = 12
Q_AUTHORITY = 13
Q_A_LAT = 14         # achievable lateral acceleration a_lat [m/s^2]
Q_MARGIN = 15        # timing margin k_t
Q_PASS_MARGIN = 16   # a threat is kept this long past its closest approach [s]
Q_MAX_COAST = 17     # longest a threat is predicted without a track [s]
Q_REID_GATE = 18     # re-identification gate around a threat's prediction [m]
Q_RETURN_GAIN = 19   # k_ret of the no-return row n . a >= -k_ret (n . v_ego) [1/s]
Q_RETREAT_MAX = 20   # largest retreat angle of a threat's escape [rad]
Q_BRAKE_GAIN = 21    # k_b of the braking nominal a_nom = -k_b v_e once threats passed [1/s]
Q_REST_SPEED = 22    # a manoeuvre ends only once |v_e| is below this [m/s]
Q_VOLUME = 23        # 1: a flight volume bounds the manoeuvre
Q_VOL_MIN = 24       # the volume's lower corner (N, E, D), 3 entries [m]
Q_VOL_MAX = 27       # its upper corner, 3 entries [m]
Q_VOL_GAIN = 30      # gamma of the face barriers [1/s]
Q_R_EGO = 31         # the vehicle's radius: its centre stays this far inside [m]
Q_BRAKE_WHEN_CLEAR = 32  # 1.0: brake during the threats too, as far as their clearance allows
Q_SIDE_SIGMA = 33    # the miss chooses the side when the sides differ by 2 this many stds
Q_SIDE_GAP = 34      # else the side more across the boresight by this much of |n . b|
N_QPARAMS = 35

# manoeuvre state
S_ACTIVE = 0
S_T_START = 1
S_ESCAPE = 2       # escape direction e, 3 entries
S_D_T = 5          # range at the latest trigger [m]
S_VREL_T = 6       # relative speed at the latest trigger [m/s]
S_THREAT_ID = 7    # track id of the manoeuvre's first threat (reporting)
S_V_START = 8      # the vehicle's velocity when the manoeuvre began, 3 entries [m/s]
N_STATE = 11

# threat memory, one row per threat
M_USED = 0
M_ID = 1           # track id backing it (or last backing it)
M_SLOT = 2         # its track slot, -1 while predicted without a track
M_T = 3            # time of the stored state [s]
M_POS = 4          # position, 3 entries [m]
M_VEL = 7          # velocity, 3 entries [m/s]
M_N = 10           # latched normal, 3 entries
M_T_PASS = 13      # predicted time the threat passes the vehicle (absolute) [s]
M_T_SEEN = 14      # last time a track backed it [s]
M_ENV = 15         # acceleration envelope at the last refresh [m/s^2]
M_COLS = 16

# per-call outputs
O_TRIGGERED = 0
O_ACTIVE = 1
O_ROWS = 2
O_OBSTACLE_ROWS = 3
O_THREAT_ID = 4
O_WIDEN = 5
O_D_T = 6
O_VREL_T = 7
O_THREATS = 8      # threats in memory
O_PREDICTED = 9    # of which predicted without a track
O_ESCAPE = 10      # escape direction, 3 entries (zero when idle)
O_VOLUME = 13      # 1: a face of the volume bounds this step's command
N_OUT = 14

# row kinds in row_slot (>= 0: an obstacle's track slot, or T + k for threat k)
ROW_BOX = -1
ROW_SPEED = -2

# counters
BK_TRIGGERS = 0
BK_MANOEUVRES = 1
BK_ENDED = 2
BK_HOLD_MAX = 3
BK_REIDENTIFIED = 4   # a lost threat taken up again by another track
BK_PREDICTED = 5      # calls with a threat predicted without a track
BK_DUPLICATES = 6     # firing tracks recognised as an existing threat
BK_PASSING_BEHIND = 7  # threat rows left out: it passes beyond R_sum behind the escape
BK_HELD = 8           # fires held back: the frame's static world disagreed with the ego
BK_VOLUME_BOUND = 9   # manoeuvre steps whose command a face of the volume bounded
BK_VOLUME_SIDE = 10   # manoeuvres that took the other side: no room on the first
BK_SIDE_HEDGED = 11   # manoeuvres whose side the hedge against an unseen ball chose
N_BCOUNTERS = 12

TINY = 1e-12
