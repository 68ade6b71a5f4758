# A user-supplied linear model: a 1 kg quadrotor linearized about hover, with
# 4 inputs (collective thrust deviation and three body torques), and a desired
# path read from a CSV file of time-stamped samples of a subset of the states.
name: quadrotor
model:
  kind: linear
  name: quadrotor
  state_names: [x, y, z, vx, vy, vz, roll, pitch, yaw, wx, wy, wz]
  state_units: [m, m, m, m/s, m/s, m/s, rad, rad, rad, rad/s, rad/s, rad/s]
  input_names: [T, Mx, My, Mz]
  input_units: [N, N m, N m, N m]
  #   x  y  z vx vy vz  roll  pitch yaw wx wy wz
  A: [[0, 0, 0, 1, 0, 0, 0,     0,    0,  0, 0, 0],
      [0, 0, 0, 0, 1, 0, 0,     0,    0,  0, 0, 0],
      [0, 0, 0, 0, 0, 1, 0,     0,    0,  0, 0, 0],
      [0, 0, 0, 0, 0, 0, 0,     9.81, 0,  0, 0, 0],
      [0, 0, 0, 0, 0, 0, -9.81, 0,    0,  0, 0, 0],
      [0, 0, 0, 0, 0, 0, 0,     0,    0,  0, 0, 0],
      [0, 0, 0, 0, 0, 0, 0,     0,    0,  1, 0, 0],
      [0, 0, 0, 0, 0, 0, 0,     0,    0,  0, 1, 0],
      [0, 0, 0, 0, 0, 0, 0,     0,    0,  0, 0, 1],
      [0, 0, 0, 0, 0, 0, 0,     0,    0,  0, 0, 0],
      [0, 0, 0, 0, 0, 0, 0,     0,    0,  0, 0, 0],
      [0, 0, 0, 0, 0, 0, 0,     0,    0,  0, 0, 0]]
  #   T    Mx    My    Mz   (mass 1 kg, inertia diag(0.01, 0.01, 0.02) kg m^2)
  B: [[0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0],
      [0, 0, 0, 0], [0, 0, 0, 0], [1.0, 0, 0, 0],
      [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0],
      [0, 100, 0, 0], [0, 0, 100, 0], [0, 0, 0, 50]]
  u_hover: [9.81, 0, 0, 0]
  u_min: [-5.0, -0.2, -0.2, -0.1]
  u_max: [5.0, 0.2, 0.2, 0.1]
basis: {s: 8, lambda: 5.0}   # s = 5 leaves 4 inputs x 5 - (12 + 4) continuity = 4 free coefficients per interval: too few to fit
controller:
  Ts: 0.01
  Q: [200, 200, 50, 10, 10, 10, 20, 20, 10, 1, 1, 1]
  R: [0.01, 10, 10, 10]
generation:
  T: 0.05
  N_pred: 25
  Q_bar: 1.0e+4
  R_bar: 1.0e-4
  beta: 4.0
trajectory:
  kind: file
  path: ../data/quadrotor_path.csv
  lead_in: 0.5
  lead_out: 1.5
learning: {T_v: 1.0, r: 0.1}
simulation:
  noise_std: 0.0        # the user model is flown against itself (plant 'linear')
seed: 0
