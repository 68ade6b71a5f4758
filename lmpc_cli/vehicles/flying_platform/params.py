"""The Flying Platform: physical parameters and hover linearization (Sec. VI-B).

The vehicle has three electric ducted fans on the corners of an equilateral
triangle; two flaps under each fan deflect its jet (thrust vectoring). Per fan
i the model's inputs are the vertical thrust :math:`T_{z,i}` and the two
horizontal components :math:`T_{x,i}, T_{y,i}` perpendicular to the two flaps.

Geometry (body frame: x forward, y left, z up, origin at the centre of mass):

* fan i sits at azimuth :math:`\\psi_i` on a circle of radius
  :math:`a = \\ell/\\sqrt{3}` (:math:`\\ell` the triangle side) around the
  centroid, which coincides with the nominal centre of mass;
* its jet leaves the nozzle, where the flap forces act, a height :math:`h`
  below the centre of mass: :math:`r_i = (a\\cos\\psi_i, a\\sin\\psi_i, -h)`;
* :math:`T_{x,i}` acts along :math:`e_{x,i} = (\\cos\\alpha_i, \\sin\\alpha_i, 0)`,
  :math:`T_{y,i}` along :math:`e_{y,i} = (-\\sin\\alpha_i, \\cos\\alpha_i, 0)`,
  :math:`T_{z,i}` along :math:`e_z`; by default :math:`\\alpha_i = \\psi_i`
  (x radial, y tangential: the three fans are identical and mounted with
  120 degree rotational symmetry).

The fan forces produce the body wrench, linear in the nine force components
(:func:`wrench_matrix`, used by both :func:`linearize` and the simulator
:mod:`lmpc_cli.vehicles.flying_platform.sim`):

.. math::
    \\begin{bmatrix} F \\\\ M \\end{bmatrix} = W f, \\qquad
    W_{:,i} = \\begin{bmatrix} e_{k,i} \\\\ (r_i - c)\\times e_{k,i} \\end{bmatrix},

with :math:`c` an (unmodelled) offset of the centre of mass, zero here.
State and input order and the frames are those of :mod:`lmpc_cli.frames`.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ... import frames, safe_yaml
from ...errors import ConfigError
from ...models import LinearModel, make_model
from ...validate import as_array, check_keys, nonnegative, positive, unknown_name

__all__ = [
    "FPParams", "default_params", "default_model", "params_from_mapping", "linearize",
    "wrench_matrix", "hover_input", "params_to_dict",
]

_TWO_PI_3 = 2.0943951023931953  # 2 pi / 3, repr-exact (also written in the YAML file)
_FOUR_PI_3 = 4.1887902047863905  # 4 pi / 3


def _ro(x: Any) -> np.ndarray:
    arr = np.array(x, dtype=float)
    arr.flags.writeable = False
    return arr


def fields_equal(a: object, b: object) -> bool:
    """``a == b`` for dataclasses with array fields: NotImplemented unless ``b`` is of
    ``a``'s type, else every field equal by :func:`numpy.array_equal`."""
    if type(b) is not type(a):
        return NotImplemented
    return all(np.array_equal(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))


@dataclasses.dataclass(frozen=True, eq=False)
class FPParams:
    """Physical parameters of the Flying Platform (SI units).

    The defaults equal ``configs/flying_platform.yaml``, where each
    unpublished value's reasoning is written down.

    Attributes
    ----------
    mass : float
        Total mass m, kg.
    inertia : (3, 3) array
        Inertia tensor J about the centre of mass in body axes, kg m^2 (SPD).
    g : float
        Gravitational acceleration, m/s^2 (along world -z).
    triangle_side : float
        Side length of the fan triangle, m (fans at ``triangle_side/sqrt(3)``
        from the centroid).
    fan_azimuths : (3,) array
        Azimuths psi_i of the fans about body z, from body x towards body y, rad.
    nozzle_height : float
        Height h of the nozzles (where the flap forces act) below the centre
        of mass, m (>= 0).
    thrust_min, thrust_max : float
        Physical range of each fan's vertical thrust T_z,i, N.
    flap_max : float
        Flap deflection limit delta_max, rad; the horizontal force of a flap
        is T_z tan(delta), |delta| <= delta_max < pi/2.
    tau_fan : float
        Time constant of each fan's thrust response (first-order lag), s.
    tau_flap : float
        Time constant of each flap's angle response (first-order lag), s.
    flap_axes : (3,) array
        Angle alpha_i of fan i's T_x,i direction about body z, rad; T_y,i
        points along alpha_i + pi/2.
    """

    mass: float = 3.0
    inertia: np.ndarray = dataclasses.field(
        default_factory=lambda: _ro([[0.040, 0.0, 0.0], [0.0, 0.040, 0.0], [0.0, 0.0, 0.070]]))
    g: float = frames.GRAVITY
    triangle_side: float = 0.30
    fan_azimuths: np.ndarray = dataclasses.field(
        default_factory=lambda: _ro([0.0, _TWO_PI_3, _FOUR_PI_3]))
    nozzle_height: float = 0.08
    thrust_min: float = 1.0
    thrust_max: float = 20.0
    flap_max: float = 0.2617993877991494  # 15 deg
    tau_fan: float = 0.05
    tau_flap: float = 0.02
    flap_axes: np.ndarray = dataclasses.field(
        default_factory=lambda: _ro([0.0, _TWO_PI_3, _FOUR_PI_3]))

    def __post_init__(self) -> None:
        for name in ("inertia", "fan_azimuths", "flap_axes"):
            object.__setattr__(self, name, _ro(getattr(self, name)))

    # -- derived geometry ------------------------------------------------
    @property
    def arm(self) -> float:
        """Distance a of each fan from the centroid, m."""
        return self.triangle_side / math.sqrt(3.0)

    def fan_positions(self, com_offset: Any = None) -> np.ndarray:
        """(3, 3) nozzle positions r_i - c relative to the centre of mass, m (rows = fans)."""
        a = self.arm
        r = np.stack([a * np.cos(self.fan_azimuths), a * np.sin(self.fan_azimuths),
                      -self.nozzle_height * np.ones(3)], axis=1)
        if com_offset is not None:
            r = r - np.asarray(com_offset, dtype=float)[None, :]
        return r

    def fan_axes(self) -> np.ndarray:
        """(3, 3, 3) unit vectors: ``axes[i, k]`` is the body direction of T_k,i (k = x, y, z)."""
        c, s = np.cos(self.flap_axes), np.sin(self.flap_axes)
        axes = np.zeros((3, 3, 3))
        axes[:, 0, 0], axes[:, 0, 1] = c, s
        axes[:, 1, 0], axes[:, 1, 1] = -s, c
        axes[:, 2, 2] = 1.0
        return axes

    def replace(self, **changes: Any) -> "FPParams":
        return dataclasses.replace(self, **changes)

    def __eq__(self, other: object) -> bool:
        return fields_equal(self, other)

    __hash__ = None  # type: ignore[assignment]


_FIELDS = tuple(f.name for f in dataclasses.fields(FPParams))
_ARRAY_SHAPES = {"inertia": (3, 3), "fan_azimuths": (3,), "flap_axes": (3,)}


def default_params() -> FPParams:
    """The built-in parameters (equal to ``configs/flying_platform.yaml``)."""
    return FPParams()


def params_to_dict(params: FPParams) -> dict:
    """All parameters as plain Python (floats and nested lists), YAML-ready."""
    out = {}
    for name in _FIELDS:
        v = getattr(params, name)
        out[name] = np.asarray(v).tolist() if name in _ARRAY_SHAPES else float(v)
    return out


# ---------------------------------------------------------------------------
# force / moment model shared with the simulator
# ---------------------------------------------------------------------------

def wrench_matrix(params: FPParams, com_offset: Any = None) -> np.ndarray:
    """Map from the nine fan force components to the body wrench.

    .. math::
        \\begin{bmatrix} F \\\\ M \\end{bmatrix} = W f, \\quad
        f = (T_{x,1}, T_{y,1}, T_{z,1}, \\dots, T_{z,3}),\\quad
        W_{:,3i+k} = \\begin{bmatrix} e_{k,i} \\\\ (r_i - c)\\times e_{k,i}\\end{bmatrix}

    Parameters
    ----------
    params : FPParams
    com_offset : (3,) array, optional
        Offset c of the true centre of mass from the nominal one, body frame, m.

    Returns
    -------
    W : (6, 9) array; rows (Fx, Fy, Fz) in N per N and (Mx, My, Mz) in N m per N,
        body frame, moments about the (true) centre of mass.
    """
    r = params.fan_positions(com_offset)
    axes = params.fan_axes()
    W = np.zeros((6, 9))
    for i in range(3):
        for k in range(3):
            e = axes[i, k]
            W[0:3, 3 * i + k] = e
            W[3:6, 3 * i + k] = np.cross(r[i], e)
    return W


def hover_input(params: FPParams) -> np.ndarray:
    """Absolute hover (trim) input: forces balancing gravity with zero moment.

    Solves :math:`W u = (0, 0, m g, 0, 0, 0)` for the input closest (least
    squares) to the equal share :math:`u_0 = (0, 0, mg/3)` per fan:
    :math:`u = u_0 + W^+ (w - W u_0)`. With the symmetric default geometry
    this is exactly :math:`u_0`.

    Returns
    -------
    u_hover : (9,) array, N, ordered as :data:`lmpc_cli.frames.INPUT_NAMES`.
    """
    W = wrench_matrix(params)
    w = np.array([0.0, 0.0, params.mass * params.g, 0.0, 0.0, 0.0])
    u0 = np.tile([0.0, 0.0, params.mass * params.g / 3.0], 3)
    tol = 1e-14 * params.mass * params.g  # round-off of cos(2 pi / 3) is ~1e-17 mg
    if np.max(np.abs(W @ u0 - w)) <= tol:
        u = u0  # symmetric geometry: the equal share is the trim (no round-off added)
    else:
        u = u0 + np.linalg.lstsq(W, w - W @ u0, rcond=None)[0]
    residual = W @ u - w
    if np.max(np.abs(residual)) > 1e-9 * params.mass * params.g:
        raise ConfigError("model: the fan geometry cannot balance gravity with zero moment "
                          f"(trim residual {np.max(np.abs(residual)):.3g})")
    return u


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def linearize(params: FPParams) -> LinearModel:
    """Hover linearization in the yaw-fixed body frame (Sec. VI-B), eq. (29) with G = I.

    With :math:`\\alpha = (\\phi, \\theta, \\psi)` and body-frame hover force
    :math:`F_0 = W u_{hover} = m g e_z`:

    .. math::
        \\dot p = v,\\quad
        \\dot v = -\\tfrac1m [F_0]_\\times \\alpha + \\tfrac1m W_F\\,u,\\quad
        \\dot\\alpha = \\omega,\\quad
        \\dot\\omega = J^{-1} W_M\\,u,

    i.e. :math:`\\ddot x = g\\theta, \\ddot y = -g\\phi`, where u is the input
    deviation from hover, :math:`W = [W_F; W_M]` from :func:`wrench_matrix`
    (the same force model as the simulator). Gyroscopic terms
    :math:`\\omega\\times J\\omega` and the Euler-rate map are second order.

    Input box on the deviations (an approximation: the flap force limit
    :math:`|T_{x,i}| \\le T_{z,i}\\tan\\delta_{max}` depends on the actual
    thrust, and is evaluated at the hover thrust; the two flap limits of a
    fan are taken independently):

    .. math::
        T_{z,min} - T_{z,i}^{h} \\le \\Delta T_{z,i} \\le T_{z,max} - T_{z,i}^{h},\\qquad
        |T_{x,i}^{h} + \\Delta T_{x,i}| \\le T_{z,i}^{h}\\tan\\delta_{max}

    Parameters
    ----------
    params : FPParams

    Returns
    -------
    LinearModel with n = 12, m = 9, G = I_12, name ``"flying_platform"``.
    """
    m = params.mass
    J = params.inertia
    W = wrench_matrix(params)
    u_h = hover_input(params)
    F0 = W[0:3] @ u_h
    A = np.zeros((12, 12))
    A[frames.POSITION, frames.VELOCITY] = np.eye(3)
    A[frames.VELOCITY, frames.ATTITUDE] = -_skew(F0) / m
    A[frames.ATTITUDE, frames.RATES] = np.eye(3)
    B = np.zeros((12, 9))
    B[frames.VELOCITY] = W[0:3] / m
    B[frames.RATES] = np.linalg.solve(J, W[3:6])
    # snap round-off (e.g. 1e-17 from cos(pi/2)) for a clean sparsity pattern
    for M in (A, B):
        M[np.abs(M) < 1e-14 * max(np.max(np.abs(M)), 1.0)] = 0.0
    tz = u_h[2::3]
    flap = tz * math.tan(params.flap_max)
    u_min = np.empty(9)
    u_max = np.empty(9)
    for i in range(3):
        for k in (0, 1):
            u_min[3 * i + k] = -flap[i] - u_h[3 * i + k]
            u_max[3 * i + k] = flap[i] - u_h[3 * i + k]
        u_min[3 * i + 2] = params.thrust_min - tz[i]
        u_max[3 * i + 2] = params.thrust_max - tz[i]
    return make_model(A, B, u_min, u_max, G=np.eye(12), u_hover=u_h,
                      state_names=list(frames.STATE_NAMES), input_names=list(frames.INPUT_NAMES),
                      state_units=list(frames.STATE_UNITS), input_units=list(frames.INPUT_UNITS),
                      name="flying_platform")


def default_model() -> LinearModel:
    """``linearize(default_params())``."""
    return linearize(default_params())


# ---------------------------------------------------------------------------
# configuration
# ---------------------------------------------------------------------------

_MODEL_KEYS = ("kind", "vehicle", "params", "overrides")
#: the parameter names of ``params``, ``overrides`` and a vehicle file (docs/config.md)
PARAM_KEYS = _FIELDS


def _check_params(values: Mapping[str, Any], where: str) -> FPParams:
    """Validate a complete mapping of parameter values and build FPParams."""
    kw: dict[str, Any] = {}
    for name in _FIELDS:
        v = values[name]
        fw = f"{where}.{name}"
        if name in _ARRAY_SHAPES:
            if isinstance(v, (str, bytes, bool, Mapping)):
                raise ConfigError(f"{fw}: expected a numeric array of shape {_ARRAY_SHAPES[name]}, "
                                  f"got {type(v).__name__}")
            kw[name] = as_array(v, fw, _ARRAY_SHAPES[name])
        elif name == "nozzle_height":
            kw[name] = nonnegative(v, fw)
        else:
            kw[name] = positive(v, fw)
    J = kw["inertia"]
    scale = float(np.max(np.abs(J)))
    if np.max(np.abs(J - J.T)) > 1e-10 * max(scale, 1e-300):
        raise ConfigError(f"{where}.inertia: must be symmetric")
    eig = np.linalg.eigvalsh(0.5 * (J + J.T))
    if eig.min() <= 1e-12 * max(scale, 1e-300):
        raise ConfigError(f"{where}.inertia: must be positive definite "
                          f"(smallest eigenvalue {eig.min():.3g})")
    # triangle inequality of the principal moments (a physical rigid body)
    if eig.max() > eig.sum() - eig.max() + 1e-12 * scale:
        raise ConfigError(f"{where}.inertia: principal moments {np.round(eig, 6).tolist()} "
                          "violate the triangle inequality of a rigid body")
    kw["inertia"] = 0.5 * (J + J.T)
    if kw["thrust_min"] >= kw["thrust_max"]:
        raise ConfigError(f"{where}.thrust_min: {kw['thrust_min']:g} N must be below "
                          f"thrust_max = {kw['thrust_max']:g} N")
    if kw["flap_max"] >= 0.5 * math.pi:
        raise ConfigError(f"{where}.flap_max: must be below pi/2 rad, got {kw['flap_max']:g}")
    params = FPParams(**kw)
    tz = hover_input(params)[2::3]
    if np.any(tz <= kw["thrust_min"]) or np.any(tz >= kw["thrust_max"]):
        raise ConfigError(
            f"{where}.thrust_max: hover needs fan thrusts {np.round(tz, 3).tolist()} N, outside "
            f"the range ({kw['thrust_min']:g}, {kw['thrust_max']:g}) N (mass {kw['mass']:g} kg)")
    return params


def _merge(values: dict, extra: Any, where: str) -> None:
    if not isinstance(extra, Mapping):
        raise ConfigError(f"{where}: expected a mapping of parameter names to values, "
                          f"got {type(extra).__name__}")
    for key, v in extra.items():
        if key not in _FIELDS:
            raise ConfigError(unknown_name(where, key, _FIELDS, what="parameter"))
        values[key] = v


def params_from_mapping(cfg: Mapping[str, Any], base_dir: Path | None = None,
                        where: str = "model") -> tuple[FPParams, dict]:
    """Build :class:`FPParams` from a config's ``model`` section.

    Accepted keys: ``kind`` (``"flying_platform"``), ``vehicle`` (a YAML file
    of parameters, relative to ``base_dir``; default: the built-in values),
    ``params`` (parameters inline; the resolved form) and ``overrides``
    (applied last). ``vehicle`` and ``params`` are mutually exclusive; keys
    missing from either take the built-in defaults.

    Returns
    -------
    params : FPParams
    resolved : dict
        ``{"kind": "flying_platform", "params": {...all values...}}``;
        ``params_from_mapping(resolved)`` reproduces ``params``.
    """
    if not isinstance(cfg, Mapping):
        raise ConfigError(f"{where}: expected a mapping, got {type(cfg).__name__}")
    check_keys({str(k): None for k in cfg}, _MODEL_KEYS, where, extra=" for a flying_platform")
    kind = cfg.get("kind", "flying_platform")
    if kind != "flying_platform":
        raise ConfigError(f"{where}.kind: expected 'flying_platform', got {kind!r}")
    if "vehicle" in cfg and "params" in cfg:
        raise ConfigError(f"{where}: give either 'vehicle' (a file) or 'params' (inline), not both")
    values = params_to_dict(default_params())
    if "vehicle" in cfg:
        ref = cfg["vehicle"]
        if not isinstance(ref, (str, Path)):
            raise ConfigError(f"{where}.vehicle: expected a file path, got {type(ref).__name__}")
        path = Path(ref)
        if not path.is_absolute() and base_dir is not None:
            path = Path(base_dir) / path
        try:
            text = path.read_text()
        except OSError as exc:
            raise ConfigError(f"{where}.vehicle: cannot read {str(path)!r}: {exc.strerror}") from None
        data = safe_yaml.load(text, f"{where}.vehicle ({path})")
        if data is None:
            data = {}
        _merge(values, data, f"{where}.vehicle ({path.name})")
    if "params" in cfg:
        _merge(values, cfg["params"], f"{where}.params")
    if "overrides" in cfg and cfg["overrides"] is not None:
        _merge(values, cfg["overrides"], f"{where}.overrides")
    params = _check_params(values, where)
    return params, {"kind": "flying_platform", "params": params_to_dict(params)}
