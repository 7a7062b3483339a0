# A gait library for a lab-scale hopper (about 3 kg, body inertia 0.05 kg m^2): each
# flight of 0.3 to 0.45 s swings the leg from -10 deg to the next touchdown angle
# (goal.psi) and extends it 3 cm, while the body pitches to goal.theta.  The motors'
# rate limits and the leg's travel are active: the short flights with a large swing
# and a small pitch cannot be flown, and the library records them as gaps (with the
# limits that bind there) instead of failing.  324 maneuvers at 2 kHz, stored in the
# integer coefficient form.
name: hop_gait
description: 3 kg lab hopper gait library, 0.3-0.45 s flights at 2 kHz, limits active
robot: {body_inertia: 0.05, leg_mass: 0.5, upper_leg_length: 0.25}
maneuver:
  duration: 0.4                       # the base; the grid sets the duration
  start: {psi: -10 deg, l: 0.0, theta: 0 deg}
  goal:  {psi: 15 deg, l: 0.03, theta: -4 deg}   # the grid sets psi and theta
limits: {psi_rate: 250 deg/s, l_rate: 1.0, l_range: [-0.05, 0.07]}
planner:
  method: refined
  parametrization: {basis: legendre, degree: 9, smooth_ends: false}
  pso: {particles: 30, iterations: 400, bounds: [-3.0, 3.0], seed: 7}
  penalty: 1.0e5
firmware:
  rate_hz: 2000
  axes:
    psi: {type: int16, lsb: auto}
    l:   {type: int16, lsb: auto}
library:
  grid:                               # row-major: goal.psi varies slowest
    goal.psi:   {from: 0 deg, to: 24 deg, steps: 9}
    goal.theta: {from: -14 deg, to: -2 deg, steps: 9}
    duration:   {from: 0.3, to: 0.45, steps: 4}
  gaps: allow                         # unreachable points are recorded, not fatal
  storage: coefficients
bus:
  protocol: hopper
  bitrate: 1000000
  heartbeat_timeout: 0.3
  axes:
    psi: {node: 1, gear_ratio: 10.0}
    l:   {node: 2, lead: 0.01}
