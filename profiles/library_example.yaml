# A maneuver library for a hopping gait: the robot of Yang (2017), section 5, with
# the flight-phase maneuver varied over a 40 x 25 grid of goals -- leg angle for the
# next touchdown (foot placement) and body attitude to reach -- 1000 maneuvers,
# each planned exactly and stored in the integer coefficient form (64 B each).
name: hop_library
description: Yang 2017 robot, 1000 flight maneuvers over goal psi and goal theta
robot: {body_inertia: 16.66, leg_mass: 10.0, upper_leg_length: 0.5}
maneuver:
  duration: 5.0
  start: {psi: 0, l: 0, theta: 0}
  goal:  {psi: -45 deg, l: 0.25, theta: 15 deg}   # the base; the grid sets psi and theta
limits: {psi_rate: null, l_rate: null, l_range: null}
planner:
  method: refined
  parametrization: {basis: legendre, degree: 9, smooth_ends: false}
  pso: {particles: 15, iterations: 600, c1: 1.49, c2: 1.49, inertia: [0.9, 0.4], bounds: [-1.0, 1.0], seed: 1}
  penalty: 1.0e4
firmware:
  rate_hz: 1000                       # setpoint ticks per second
  replan: true                        # hop_library_replan.c: the exact maneuver at liftoff
  axes:
    psi: {type: int16, lsb: auto}     # one LSB for the whole library: the finest
    l:   {type: int16, lsb: auto}     # that fits its fastest maneuver with 10 % headroom
library:
  grid:                               # row-major: goal.psi varies slowest
    goal.psi:   {from: -60 deg, to: -30 deg, steps: 40}
    goal.theta: {from: 5 deg, to: 25 deg, steps: 25}
  gaps: refuse                        # an unreachable point fails the build
  storage: coefficients               # or: tables (small libraries)
bus:
  protocol: hopper
  bitrate: 1000000
  heartbeat_timeout: 0.3
  axes:
    psi: {node: 1, gear_ratio: 10.0}
    l:   {node: 2, lead: 0.01}
