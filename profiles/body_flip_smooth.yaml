# Pure body reorientation: the leg ends where it started (psi and l back to 0)
# and the body has turned by 20 deg, a net rotation that only the
# nonholonomic loop of leg swing and extension can produce.  Smooth ends:
# velocity *and* acceleration start and end at zero, so each motor's torque
# starts and ends at zero too.  A direct degree-9 basis (beyond the paper).
name: body_flip_smooth
description: paper robot, 3 s, net 20 deg body turn with the leg returning home, smooth ends
robot: {body_inertia: 16.66, leg_mass: 10.0, upper_leg_length: 0.5}
maneuver:
  duration: 3.0
  start: {psi: 0 deg, l: 0.0, theta: 0 deg}
  goal:  {psi: 0 deg, l: 0.0, theta: 20 deg}
limits: {l_range: [-0.3, 0.6]}
planner:
  method: refined
  parametrization: {basis: legendre, degree: 9, smooth_ends: true}
  pso: {particles: 20, iterations: 600, bounds: [-5.0, 5.0], seed: 3}
  penalty: 1.0e4
firmware:
  rate_hz: 1000
  axes:
    psi: {type: int32, lsb: 1.0e-5}
    l:   {type: int16, lsb: auto}
bus:
  protocol: hopper                    # or: odrive
  bitrate: 1000000                    # nominal, for the pre-flight bus-load check
  heartbeat_timeout: 0.3              # s
  axes:
    psi: {node: 1, gear_ratio: 10.0}  # odrive: motor turns per joint turn
    l:   {node: 2, lead: 0.01}        # odrive: metres of extension per motor turn
