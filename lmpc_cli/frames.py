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

import math

import numpy as np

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


def rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(3, 3) R = Rz(yaw) Ry(pitch) Rx(roll), body -> world, of the ZYX Euler angles (rad)."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(4,) the unit quaternion (w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll) (:func:`rotation`)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


def quaternion_to_euler(q) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw), rad, of the quaternion (w, x, y, z) (normalized here)."""
    w, x, y, z = np.asarray(q, dtype=float) / max(np.linalg.norm(q), 1e-300)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def quaternion_to_matrix(q) -> np.ndarray:
    """(3, 3) the rotation matrix of the quaternion (w, x, y, z) (normalized here)."""
    w, x, y, z = np.asarray(q, dtype=float) / max(np.linalg.norm(q), 1e-300)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
