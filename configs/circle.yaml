# The paper's experiment (Section VI-C): the Flying Platform tracks a circle of
# 20 cm diameter in 6 s, counter-clockwise, starting from the origin; six trials.
name: circle
model:
  kind: flying_platform
  vehicle: flying_platform.yaml      # physical parameters, relative to this file
  # G of eq. (29): how the learned disturbance enters. 'actuated' = the velocity and
  # body-rate rows (forces and torques of a rigid body, nv = 6). The paper's choice,
  # G = I_12 (Section VI-C), is 'identity': it also learns "disturbances" on the
  # position and attitude rows, where only differentiated measurement noise lives.
  # Measured on this simulator (six trials, same seeds, learned vs not learned):
  # with the default disturbance both reduce the RMS error 13-15x; with noise only,
  # 'identity' made tracking up to 18% worse (trial 2), 'actuated' at most 5%.
  G: actuated
basis:
  s: 5                # Section VI-C
  lambda: 5.0         # 1/s, Section VI-C
  t_constraints: gauss-laguerre
controller:
  Ts: 0.01            # s, 100 Hz
  # Q, R: Section VI-C (defaults); state order x y z vx vy vz roll pitch yaw wx wy wz
  Q: [200, 200, 30, 10, 10, 10, 40, 40, 10, 10, 10, 5]
  R: [1.7e-3, 0.85e-3, 15.0e-3, 1.7e-3, 0.85e-3, 15.0e-3, 1.7e-3, 0.85e-3, 15.0e-3]
  solver: gfdg
  # The online problem (README, "Design choices"): the plan's 5 Laguerre functions
  # zero-padded to 12 (exact: the functions of one lambda are nested) and Gauss-Radau
  # instants (t_1 = 0: the applied input is itself constrained). The paper's online law is
  # s: 5 with gauss-laguerre; where the box binds it settles far off the path.
  s: 12
  t_constraints: gauss-radau
  offset_free: false  # the paper flew without an in-flight estimate; see configs/circle_wind.yaml
generation:
  T: 0.05             # s, Table I
  N_pred: 25          # Table I
  Q_bar: {x: 1.0e+4, y: 1.0e+4, z: 1.0e+4, yaw: 1.0e+2}
  R_bar: 1.0e-4
  beta: 4.0           # start weighting (1/s); 0 = the paper's unweighted fit
trajectory:
  kind: circle
  diameter: 0.2       # m
  period: 6.0         # s
  direction: ccw
  lead_in: 1.0        # s of hover before the circle
  lead_out: 1.5       # s of hover after it
learning:
  Q_KF: 0.1           # Section VI-C: 1e-1 I
  R_KF: 1.0e-5        # Section VI-C: 1e-5 I
  T_v: 1.0            # s, Table I
  r: 0.1              # Table I
simulation:
  # Repeatable disturbances of the simulated vehicle (plants/sim.py; defaults in
  # lmpc_cli/plants/sim.py): a centre-of-mass offset (10, -8, 0) mm, fan thrust gain
  # errors (+2, -1.5, -0.5) % and flap biases of 0.25-0.5 deg, all multiplied by
  # disturbance_scale. 1.5 (CoM offset 19 mm, the battery ~9 cm off centre) makes the
  # first trial miss the circle by about 9 mm RMS, as the deviations in the paper's
  # Fig. 4 suggest; 1.0 gives about 4 mm, 2.0 saturates the flaps. Noise (motion
  # capture 0.3 mm / 1 mrad, velocity 5 mm/s, gyro 5 mrad/s) is seeded per trial.
  disturbance_scale: 1.5
seed: 0
