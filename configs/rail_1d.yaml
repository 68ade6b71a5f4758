# A user's 1-D model, written from docs/config.md: a cart of 1.5 kg on a rail with viscous
# friction 0.6 N s/m, pushed by a force F of at most 3 N. States x (m) and vx (m/s):
# dx/dt = vx, dvx/dt = -0.4 vx + F / 1.5. The trajectory file gives x and vx: out 0.3 m and
# back in 4 s, x = 0.15 (1 - cos(2 pi t / 4)) (data/rail_1d_path.csv). The simulated cart is the
# model itself with measurement noise and a constant drag of 0.3 m/s^2 against +x (a force of
# 0.45 N), which the trials learn.
#   make trials CONFIG=configs/rail_1d.yaml TRIALS=3 OUT=runs/rail_1d
name: rail_1d
model:
  kind: linear
  name: rail_1d
  state_names: [x, vx]
  state_units: [m, m/s]
  input_names: [F]
  input_units: [N]
  A: [[0, 1], [0, -0.4]]        # 1/s
  B: [[0], [0.6667]]            # 1/kg
  G: [[0], [1]]                 # the disturbance enters as an acceleration (nv = 1)
  u_min: [-3.0]                 # N, deviation from u_hover (0)
  u_max: [3.0]
basis: {s: 5, lambda: 5.0}
controller:
  Ts: 0.01                      # s
  Q: {x: 100, vx: 1}
  R: [0.01]
generation:
  T: 0.05                       # s
  N_pred: 25
  Q_bar: {x: 1.0e+4, vx: 1.0e+2} # the states the file specifies
  R_bar: 1.0e-4
  beta: 4.0
trajectory:
  kind: file
  path: ../data/rail_1d_path.csv  # relative to this file
  lead_in: 0.5                  # s
  lead_out: 1.0
learning: {T_v: 1.0, r: 0.1}
simulation:
  noise_std: [1.0e-4, 1.0e-3]   # m, m/s
  disturbance: [-0.3]           # m/s^2, v of (29) through G
seed: 0
