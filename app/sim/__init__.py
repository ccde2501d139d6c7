"""Simulated ABB IRB120 slave arm, task boards and contact detection (issue 4).

The arm is position-controlled like the real robot: a Cartesian velocity command becomes joint motion by
damped least squares; pybullet only places the bodies and answers contact queries. Contact results are
turned into the typed events of :mod:`app.sim.events` that the pure scoring machines consume.
"""
