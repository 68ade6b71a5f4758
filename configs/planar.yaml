# A planar model, written from docs/config.md: a double integrator in x and y (a puck on an air
# table, or a vehicle commanded in acceleration), at most 2 m/s^2 on each axis. States x, y (m),
# vx, vy (m/s); inputs ax, ay (m/s^2). The trajectory file gives x, y, vx and vy: a figure eight
# 0.4 m wide in 8 s, starting and ending at rest (data/planar_path.csv); the built-in shapes need
# a z state, so kind: file. The simulated plant is the model itself with measurement noise and
# a constant disturbing acceleration (0.15, -0.1) m/s^2, which the trials learn.
#   make trials CONFIG=configs/planar.yaml TRIALS=3 OUT=runs/planar
name: planar
model:
  kind: linear
  name: planar
  state_names: [x, y, vx, vy]
  state_units: [m, m, m/s, m/s]
  input_names: [ax, ay]
  input_units: [m/s^2, m/s^2]
  A: [[0, 0, 1, 0], [0, 0, 0, 1], [0, 0, 0, 0], [0, 0, 0, 0]]   # 1/s
  B: [[0, 0], [0, 0], [1, 0], [0, 1]]
  G: [[0, 0], [0, 0], [1, 0], [0, 1]]   # disturbing accelerations (nv = 2)
  u_min: [-2.0, -2.0]           # m/s^2
  u_max: [2.0, 2.0]
basis: {s: 5, lambda: 5.0}
controller:
  Ts: 0.01                      # s
  Q: {x: 100, y: 100, vx: 1, vy: 1}
  R: [0.01, 0.01]
generation:
  T: 0.05                       # s
  N_pred: 25
  Q_bar: {x: 1.0e+4, y: 1.0e+4, vx: 1.0e+2, vy: 1.0e+2}
  R_bar: 1.0e-4
  beta: 4.0
trajectory:
  kind: file
  path: ../data/planar_path.csv
  lead_in: 0.5                  # s
  lead_out: 1.0
learning: {T_v: 1.0, r: 0.1}
simulation:
  noise_std: [1.0e-4, 1.0e-4, 1.0e-3, 1.0e-3]   # m, m, m/s, m/s
  disturbance: [0.15, -0.1]     # m/s^2
seed: 0
