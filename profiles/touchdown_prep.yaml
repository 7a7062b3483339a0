# A lab-scale hopper (about 3 kg) preparing for touchdown in a 0.45 s flight:
# swing the leg forward by 25 deg and extend it 4 cm while keeping the body
# pitching the body by only 6 deg.  The motors' rate limits and the leg's travel bound
# the plan; all three limits are active in the optimum.
name: touchdown_prep
description: 3 kg lab hopper, 0.45 s flight, leg swing for touchdown with motor limits
robot: {body_inertia: 0.045, leg_mass: 0.45, upper_leg_length: 0.22}
maneuver:
  duration: 0.45
  start: {psi: -10 deg, l: 0.0, theta: 0 deg}
  goal:  {psi: 15 deg, l: 0.04, theta: -6 deg}
limits: {psi_rate: 72 deg/s, l_rate: 0.8, l_range: [-0.05, 0.06]}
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
bus:
  protocol: hopper                    # or: odrive
  bitrate: 1000000                    # nominal, for the pre-flight bus-load check
  heartbeat_timeout: 0.3              # s
  axes:
    psi: {node: 1, gear_ratio: 10.0}  # odrive: motor turns per joint turn
    l:   {node: 2, lead: 0.01}        # odrive: metres of extension per motor turn
