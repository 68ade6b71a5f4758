# A PX4 quadrotor under offboard attitude control (lmpc_cli/vehicles/px4_quadrotor.py):
# the controller commands roll and pitch setpoints, a yaw rate and the collective thrust
# (SET_ATTITUDE_TARGET over MAVLink: lmpc fly --plant mavlink://HOST:PORT, docs/px4.md);
# PX4's attitude loop is modelled as a first-order response per axis (ETH mav_control_rw's
# linear MPC model). It tracks a circle of 1 m diameter in 6 s at constant altitude,
# counter-clockwise, from the local origin. The simulated vehicle's inner loop, hover
# thrust and drag differ from the model's and a steady wind blows: repeatable errors the
# trials learn.
name: px4_quadrotor
model:
  kind: px4_quadrotor
  tau_roll: 0.20      # s, first-order roll response of PX4's attitude loop (identify yours)
  tau_pitch: 0.20     # s
  gain_roll: 1.0
  gain_pitch: 1.0
  drag: [0.01, 0.01, 0.0]   # 1/s, linear drag
  hover_thrust: 0.5   # normalized; PX4's MPC_THR_HOVER (set it from your hover log)
  tilt_max: 0.35      # rad, roll/pitch setpoint box (20 deg)
  yaw_rate_max: 1.0   # rad/s
  thrust_max: 4.0     # m/s^2, thrust deviation box either way
basis: {s: 6, lambda: 4.0}   # 1/s; not 5: 1/tau_roll = 5 is an eigenvalue of A, (10) would be singular
controller:
  Ts: 0.01            # s, 100 Hz setpoints (PX4 needs > 2 Hz)
  # Q, R: the vehicle's defaults (x y z vx vy vz roll pitch yaw | roll pitch yawrate thrust)
generation:
  T: 0.05
  Q_bar: {x: 1.0e+4, y: 1.0e+4, z: 1.0e+4, yaw: 1.0e+2}
  R_bar: 1.0e-4
  beta: 4.0
trajectory:
  kind: circle
  diameter: 1.0       # m
  period: 6.0         # s
  direction: ccw
  lead_in: 1.0
  lead_out: 1.5
safety:
  box_min: [-2.0, -2.0, -1.0]   # m, around the local origin where offboard starts
  box_max: [2.0, 2.0, 1.0]
  max_tilt: 0.6                 # rad
  # 5 ticks (50 ms) without a state end the flight: at 5 % loss, 3 in a row would happen once
  # in ~8000 ticks (a flight in ten), 5 in a row once in ~3 million
  state_timeout_periods: 5
simulation:
  tau_roll: 0.22      # s, the true inner loop (the model says 0.20)
  tau_pitch: 0.18
  gain_roll: 0.95
  gain_pitch: 1.05
  hover_thrust: 0.52  # the true hover thrust (the model's 0.5: 4% thrust error)
  drag_quadratic: 0.1 # 1/m
  wind: [0.3, -0.2, 0.0]   # m/s^2, steady
seed: 0
