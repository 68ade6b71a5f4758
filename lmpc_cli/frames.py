"""Frames, state order and input order: fixed here, once, for the whole package.

Conventions (see docs/ARTIFACTS.md and the paper, Section VI-B):

* SI units; time in s; angles in rad; forces in N.
* World frame: x, y horizontal, z up (gravity along -z).
* Attitude: roll, pitch, yaw (ZYX Euler angles, rotation body -> world
  R = Rz(yaw) Ry(pitch) Rx(roll)). Body rates wx, wy, wz are expressed in the
  yaw-fixed body frame of the paper's model (at hover they equal the Euler
  angle rates).
* The Flying Platform state vector (n = 12) is ordered
  (x, y, z, vx, vy, vz, roll, pitch, yaw, wx, wy, wz).
* The Flying Platform input vector (m = 9) is ordered
  (Tx1, Ty1, Tz1, Tx2, Ty2, Tz2, Tx3, Ty3, Tz3), deviations from hover, in N.
* Coefficient vectors follow eq. (1): eta_x = (eta_x,1, ..., eta_x,n) with
  eta_x,i in R^s the coefficients of state i ("state-major"); likewise eta_u
  and eta_v.
"""

STATE_NAMES = ("x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "wx", "wy", "wz")
STATE_UNITS = ("m", "m", "m", "m/s", "m/s", "m/s", "rad", "rad", "rad", "rad/s", "rad/s", "rad/s")
INPUT_NAMES = ("Tx1", "Ty1", "Tz1", "Tx2", "Ty2", "Tz2", "Tx3", "Ty3", "Tz3")
INPUT_UNITS = ("N",) * 9

#: indices into the Flying Platform state vector
IX, IY, IZ = 0, 1, 2
IVX, IVY, IVZ = 3, 4, 5
IROLL, IPITCH, IYAW = 6, 7, 8
IWX, IWY, IWZ = 9, 10, 11
POSITION = slice(0, 3)
VELOCITY = slice(3, 6)
ATTITUDE = slice(6, 9)
RATES = slice(9, 12)

GRAVITY = 9.81  # m/s^2, along -z
