# A small maneuver library for the tests and the golden files: the paper's robot, a 1 s
# flight, 3 x 2 goals (psi, theta); degree-5 basis and a short swarm, for speed.
name: small_lib
description: test library, 3 x 2 goals
robot: {body_inertia: 16.66, leg_mass: 10.0, upper_leg_length: 0.5}
maneuver:
  duration: 1.0
  start: {psi: 0, l: 0, theta: 0}
  goal:  {psi: -30 deg, l: 0.1, theta: 2 deg}
limits: {psi_rate: null, l_rate: null, l_range: null}
planner:
  method: refined
  parametrization: {basis: legendre, degree: 5, smooth_ends: false}
  pso: {particles: 12, iterations: 150, bounds: [-1.0, 1.0], seed: 3}
  penalty: 1.0e4
firmware:
  rate_hz: 500
  axes:
    psi: {type: int16, lsb: auto}
    l:   {type: int16, lsb: auto}
library:
  grid:
    goal.psi:   {from: -40 deg, to: -20 deg, steps: 3}
    goal.theta: {from: 1 deg, to: 3 deg, steps: 2}
bus:
  protocol: hopper
  bitrate: 1000000
  heartbeat_timeout: 0.3
  axes:
    psi: {node: 1, gear_ratio: 10.0}
    l:   {node: 2, lead: 0.01}
