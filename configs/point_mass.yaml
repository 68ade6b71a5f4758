# The example vehicle (lmpc_cli/vehicles/point_mass.py, one module and one line in
# lmpc_cli/vehicles/__init__.py): a point mass commanded in acceleration tracks a circle of
# 20 cm diameter in 3 s. Its simulator has quadratic drag and a constant disturbing
# acceleration, both repeatable: the second trial, planned with what the first learned,
# tracks better.
name: point_mass
model:
  kind: point_mass
  a_max: 2.0          # m/s^2, the box on each axis' acceleration (deviation from hover)
controller:
  Ts: 0.01            # s; Q, R: the point mass's defaults (its default_weights)
generation:
  T: 0.05             # s
  Q_bar: {x: 1.0e+4, y: 1.0e+4, z: 1.0e+4}
  R_bar: 1.0e-4
  beta: 4.0
trajectory:
  kind: circle
  diameter: 0.2       # m
  period: 3.0         # s
  specify_yaw: false  # a point mass has no yaw
  lead_in: 0.5
  lead_out: 0.5
simulation:
  drag: 0.5                     # 1/m: -drag |v| v
  disturbance: [0.2, -0.1, 0.0] # m/s^2, constant
seed: 0
