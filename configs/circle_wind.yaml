# The paper's circle (20 cm in 6 s) where the disturbance is not constant: a wind jet
# that the path crosses and aerodynamic drag, on top of configs/circle.yaml's
# centre-of-mass offset, gain errors and flap biases. This is the configuration to start
# from for real work (README, "Which configuration to start from"): the online basis of
# the defaults (s = 12, Gauss-Radau instants), the offset-free in-flight estimate for what
# is constant, and the trial-to-trial learning (Section V) for what repeats along the path.
name: circle_wind
model:
  kind: flying_platform
  vehicle: flying_platform.yaml
  G: actuated
basis:
  s: 5
  lambda: 5.0
  t_constraints: gauss-laguerre
controller:
  Ts: 0.01
  Q: [200, 200, 30, 10, 10, 10, 40, 40, 10, 10, 10, 5]
  R: [1.7e-3, 0.85e-3, 15.0e-3, 1.7e-3, 0.85e-3, 15.0e-3, 1.7e-3, 0.85e-3, 15.0e-3]
  solver: gfdg
  s: 12                    # online basis (the plan's 5, zero-padded exactly)
  t_constraints: gauss-radau
  offset_free: true        # in-flight estimate of the constant part of the disturbance
  offset_free_gain: 0.05   # time constant ~20 periods (0.2 s)
generation:
  T: 0.05
  N_pred: 25
  Q_bar: {x: 1.0e+4, y: 1.0e+4, z: 1.0e+4, yaw: 1.0e+2}
  R_bar: 1.0e-4
  beta: 4.0
trajectory:
  kind: circle
  diameter: 0.2            # m; centre (0, 0.1): the path passes (-0.1, 0.1) at t = 1 + 4.5 s
  period: 6.0
  direction: ccw
  lead_in: 1.0
  lead_out: 1.5
learning:
  Q_KF: 0.1
  R_KF: 1.0e-5
  T_v: 0.5                 # s; Table I has 1.0: half that resolves the one-second crossing of the jet
  r: 0.1
simulation:
  disturbance_scale: 1.5
  # A jet of air across the left of the circle (a fan or an open door): 8.4 N peak
  # (2.8 m/s^2 on the 3 kg vehicle, a leaf blower at close range) along (+x, -y), a
  # Gaussian region of 5 cm radius centred on the path; the vehicle crosses it in about
  # a second, faster than the in-flight estimate (0.2 s lag) follows it.
  jet_force: [5.0, -2.5, 0.0]    # N, before disturbance_scale (x 1.5: 8.4 N)
  jet_center: [-0.1, 0.1, 0.0]   # m, world frame
  jet_radius: 0.05               # m
  # Linear drag: 2 N s/m x 1.5 = 3 N s/m, 0.3 N at the circle's 0.1 m/s.
  drag: 2.0
seed: 0
