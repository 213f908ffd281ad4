"""doa-daemon: mmWave radar perception and evasive control for small quadrotors.

The pipeline follows Mandaokar and Rinner, "RADAR Perception for Dynamic Obstacle
Avoidance onboard small-scale Quadrotor UAVs": TI TLV frames -> detection (dynamic
filter, DBSCAN, boxes) -> SAFE-IMM tracking -> DR-ACBF avoidance (DR-CVaR trigger,
acceleration barrier, Gauss-Southwell projection) -> PX4 acceleration setpoints.
"""

from doa_daemon import _numba_cache

__version__ = "0.1.0"
NUMBA_CACHE_DIR = _numba_cache.configure()
