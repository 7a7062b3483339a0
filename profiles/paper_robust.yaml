# The example of Yang (2017), section 5 (profiles/paper_example.yaml), planned robustly:
# theta(T) held for any robot with I/m within 10 % and d within 1 cm of the model's.
name: paper_robust
description: Yang 2017 section 5 example, robust to I/m within 10 % and d within 1 cm
robot: {body_inertia: 16.66, leg_mass: 10.0, upper_leg_length: 0.5}
maneuver:
  duration: 5.0
  start: {psi: 0, l: 0, theta: 0}
  goal:  {psi: -45 deg, l: 0.25, theta: 15 deg}
limits: {psi_rate: null, l_rate: null, l_range: null}
planner:
  method: refined
  parametrization: {segments: 5, degree: 5, smooth_ends: false}
  pso: {particles: 15, iterations: 600, c1: 1.49, c2: 1.49, inertia: [0.9, 0.4], bounds: [-1.0, 1.0], seed: 1}
  penalty: 1.0e4
  robust:
    inertia_ratio: 10 %               # +- of I/m: "x %" of it, or m^2
    upper_leg_length: 0.01            # +- of d: m, or "x %" of it
    tolerance: 0.01 deg               # first-order worst-case theta(T) miss over the box
                                      # (or weight: energy per rad^2 of the first-order miss)
firmware:
  rate_hz: 1000                       # setpoint ticks per second
  axes:
    psi: {type: int16, lsb: 1.0e-4}   # rad/s per LSB
    l:   {type: int16, lsb: 5.0e-5}   # m/s per LSB (the robust plan peaks at 1.34 m/s)
bus:
  protocol: hopper                    # or: odrive
  bitrate: 1000000                    # nominal, for the pre-flight bus-load check
  heartbeat_timeout: 0.3              # s
  axes:
    psi: {node: 1, gear_ratio: 10.0}  # odrive: motor turns per joint turn
    l:   {node: 2, lead: 0.01}        # odrive: metres of extension per motor turn
