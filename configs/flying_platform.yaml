# Physical parameters of the Flying Platform (Sferrazza et al., Sec. VI;
# Muehlebach & D'Andrea, Mechatronics 42, 2017). SI units, angles in rad.
# Read by lmpc_cli.vehicle.params_from_mapping (model: {vehicle: flying_platform.yaml});
# the values must equal lmpc_cli.vehicle.FPParams defaults (tests/test_vehicle.py checks).
# Published: three Schuebeler DS-51-DIA-HST ducted fans (93 mm inner diameter, ~0.6 kg
# each) on an equilateral triangle of 0.30 m sides; two flaps per fan. Everything
# else below is CHOSEN, with the reasoning beside it.

# Total mass, kg. Chosen: 3 fans with motors 1.8 kg + LiPo pack for ~1.5 kW of EDF
# power ~0.6 kg + carbon honeycomb frame, flaps, servos, PX4, Gumstix, ESCs ~0.6 kg.
mass: 3.0

# Inertia tensor about the centre of mass, body axes (x fwd, y left, z up), kg m^2.
# Chosen: the fans as point masses 3 x 0.6 kg at 0.173 m give Izz = 0.054 and
# Ixx = Iyy = 0.027; the fans' own extent (duct radius ~5 cm, ~12 cm tall),
# the battery hung ~8 cm below the CoM and the frame plate add ~0.013 (x, y) and
# ~0.016 (z). Products of inertia taken zero (120 degree symmetry of the design).
inertia:
  - [0.040, 0.0, 0.0]
  - [0.0, 0.040, 0.0]
  - [0.0, 0.0, 0.070]

# Gravitational acceleration, m/s^2 (lmpc_cli.frames.GRAVITY).
g: 9.81

# Side of the fan triangle, m (published); fans sit 0.30/sqrt(3) = 0.1732 m from
# the centroid, which is the nominal centre of mass.
triangle_side: 0.3

# Azimuths of fans 1, 2, 3 about body z, from body x towards body y, rad:
# 0, 120, 240 deg (fan 1 on the body x axis). Chosen numbering/orientation.
fan_azimuths: [0.0, 2.0943951023931953, 4.1887902047863905]

# Height of the nozzle exits (where the flap forces act) below the centre of
# mass, m. Chosen: the ~12 cm fan + nozzle unit is the heaviest part, so the CoM
# lies near the fans' mid-height; the flaps sit at the exit ~8 cm below it.
nozzle_height: 0.08

# Range of each fan's vertical thrust T_z,i, N. Chosen max 20 N: a DS-51-DIA HST
# gives 20-30 N static thrust with a 6S-8S motor; 20 N leaves a thrust-to-weight
# of 2.0 (hover needs 9.81 N per fan). Min 1 N: the ESCs keep the fans spinning
# (flap authority, fast spool-up), never stopped in flight.
thrust_min: 1.0
thrust_max: 20.0

# Flap deflection limit delta_max, rad (15 deg). Chosen: flap vectoring stays
# roughly linear (T_x ~ T_z tan delta) and loss-free only up to ~15-20 deg before
# the jet separates from the flap; 15 deg gives |T_x,i| <= 2.63 N per flap at hover.
flap_max: 0.2617993877991494

# Fan thrust time constant (first-order lag), s. Chosen: 93 mm EDFs spool with
# ~50 ms time constants around hover (rotor inertia vs. motor torque margin).
tau_fan: 0.05

# Flap angle time constant (first-order lag), s. Chosen: digital micro-servos at
# ~0.06 s/60 deg behave like a ~20 ms lag for the few-degree steps used in flight.
tau_flap: 0.02

# Direction of T_x,i (perpendicular to flap x of fan i) about body z, rad; T_y,i
# is 90 deg further. Chosen: identical fans mounted with 120 deg symmetry, T_x,i
# radial (outwards) and T_y,i tangential, so T_y,i makes the yaw moment.
flap_axes: [0.0, 2.0943951023931953, 4.1887902047863905]
