"""Simulation for tests, samples and benchmarks: obstacle throws and the vehicle.

* :mod:`.throw`: ball throws (start, speed, aim, optional gravity).
* :mod:`.vehicle`: the quadrotor's response to acceleration setpoints (double
  integrator, dead time, tilt-rate-limited lag fitted to PX4 SITL).

Nothing in the daemon's runtime path imports this package.
"""
