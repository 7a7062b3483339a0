"""The two driven axes and their units: the one place that names them (no imports).

Every table, polynomial, C macro, CAN frame and DBC signal of an axis goes by
these names, in this order (the order of the controls u = (u1, u2)).
"""

AXES = ("psi", "l")
"""Leg angle psi (rad) and leg extension l (m), in control order."""

POSITION_UNIT = {"psi": "rad", "l": "m"}
VELOCITY_UNIT = {"psi": "rad/s", "l": "m/s"}
"""SI unit of each axis' velocity: the unit of its control, table and setpoint."""
