"""``lmpc export ARTIFACT -o OUT.mcap`` (Foxglove) or ``--format csv`` (spreadsheets, PlotJuggler).

An artifact is read with the hardened readers of :mod:`lmpc_cli.artifacts` (a flight or a
plan) and written as timestamped channels, JSON-encoded with a JSON schema per channel
(MCAP ``message_encoding: json``, ``schema encoding: jsonschema``), the conventions
Foxglove reads natively. Log and publish times are the flight's time ``t`` (s from the
start) in ns; every message carries ``timestamp: {sec, nsec}``.

Channels of a flight (``lmpc.flight``):

============================= ================================ =======================================
topic                         schema                           content, per step
============================= ================================ =======================================
``/state``                    ``lmpc.State``                   the estimate the controller flew from,
                                                               one field per state (model units)
``/state/true``               ``lmpc.State``                   the simulator's true state (sim only)
``/reference``                ``lmpc.State``                   the plan's state at the step
``/input/applied``            ``lmpc.Input``                   the input applied (sent to the
                                                               vehicle), deviation from hover
                                                               (model units)
``/input/commanded``          ``lmpc.Input``                   the controller's first input before
                                                               clipping to the box (the same units)
``/input/reference``          ``lmpc.Input``                   the plan's input
``/pose``, ``/reference/pose`` ``foxglove.PoseInFrame``        position and attitude quaternion (frame
                                                               ``world``), when the model has x, y, z
                                                               (and roll, pitch, yaw)
``/timing``                   ``lmpc.Timing``                  solve_s, step_s, iterations,
                                                               deadline_miss, converged
``/link``                     ``lmpc.Summary``                 once, at the end: the log's numeric
                                                               summaries (link counters, jitter, ...)
``/flight``                   ``lmpc.FlightInfo``              once, at the start: status, reason,
                                                               plant, controller, solver, config
============================= ================================ =======================================

A plan (``lmpc.plan``) gives ``/plan/state``, ``/plan/input`` and ``/plan/desired`` (the
desired samples, null where unspecified); a learned file (``lmpc.learned``) the posterior
mean of the disturbance, ``/learned/disturbance`` (``v0`` .. , the columns of G), and its
standard deviation, ``/learned/disturbance_std``, every Ts. Non-finite numbers are written as ``null``
(JSON has no NaN). A log written before the ``u_commanded`` dataset existed has no
``/input/commanded`` channel.
"""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path

import numpy as np

from . import frames
from .artifacts import FLIGHT, LEARNED, PLAN, check_output, read_flight, read_learned, read_plan, schema_of
from .errors import ConfigError

FORMATS = ("mcap", "csv")


def _num(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def _stamp(t: float) -> dict:
    ns = int(round(float(t) * 1e9))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _time_schema() -> dict:
    return {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}


def _record_schema(title: str, names: list[str], units: list[str] | None = None, kinds: dict | None = None) -> dict:
    props = {"timestamp": _time_schema()}
    for i, n in enumerate(names):
        kind = (kinds or {}).get(n, "number")
        p = {"type": [kind, "null"] if kind == "number" else kind}
        if units:
            p["description"] = units[i]
        props[n] = p
    return {"title": title, "type": "object", "properties": props}


POSE_SCHEMA = {
    "title": "foxglove.PoseInFrame", "type": "object",
    "properties": {
        "timestamp": _time_schema(), "frame_id": {"type": "string"},
        "pose": {"type": "object", "properties": {
            "position": {"type": "object", "properties": {c: {"type": "number"} for c in "xyz"}},
            "orientation": {"type": "object", "properties": {c: {"type": "number"} for c in "xyzw"}}}}},
}


def _orientation(roll: float, pitch: float, yaw: float) -> dict:
    """Foxglove's ``{x, y, z, w}`` of the attitude's quaternion (:func:`lmpc_cli.frames.euler_to_quaternion`)."""
    w, qx, qy, qz = frames.euler_to_quaternion(roll, pitch, yaw).tolist()
    return {"x": qx, "y": qy, "z": qz, "w": w}


def channels(path: str | Path) -> list[tuple[str, dict, list[tuple[float, dict]]]]:
    """The channels of an artifact: (topic, JSON schema, [(time s, message dict)])."""
    path = Path(path)
    schema = schema_of(path)
    if schema == FLIGHT:
        return _flight_channels(read_flight(path))
    if schema == PLAN:
        return _plan_channels(read_plan(path))
    if schema == LEARNED:
        return _learned_channels(read_learned(path))
    raise ConfigError(f"lmpc export: {path}: a {schema} has no time series to export (a flight or a plan has)")


def _series(topic, title, t, values, names, units=None):
    schema = _record_schema(title, names, units)
    msgs = [(float(t[k]), {"timestamp": _stamp(t[k]), **{n: _num(values[k, i]) for i, n in enumerate(names)}})
            for k in range(len(t))]
    return topic, schema, msgs


def _poses(topic, t, x, names):
    if not {"x", "y", "z"} <= set(names):
        return None
    ip = [names.index(c) for c in "xyz"]
    ia = [names.index(c) if c in names else None for c in ("roll", "pitch", "yaw")]
    msgs = []
    for k in range(len(t)):
        if not np.all(np.isfinite(x[k, ip])):
            continue
        ang = [float(x[k, i]) if i is not None and np.isfinite(x[k, i]) else 0.0 for i in ia]
        msgs.append((float(t[k]), {"timestamp": _stamp(t[k]), "frame_id": "world", "pose": {
            "position": dict(zip("xyz", (float(v) for v in x[k, ip]))), "orientation": _orientation(*ang)}}))
    return topic, POSE_SCHEMA, msgs


def _flight_channels(fl) -> list:
    model = fl.model
    n, m = fl.x.shape[1], fl.u.shape[1]
    sn = list(model.state_names) if model is not None else [f"x{i}" for i in range(n)]
    su = list(model.state_units) if model is not None else None
    inn = list(model.input_names) if model is not None else [f"u{i}" for i in range(m)]
    iu = list(model.input_units) if model is not None else None
    t = fl.t
    out = [_series("/state", "lmpc.State", t, fl.x, sn, su)]
    if fl.x_true is not None:
        out.append(_series("/state/true", "lmpc.State", t, fl.x_true, sn, su))
    out.append(_series("/reference", "lmpc.State", t, fl.x_ref, sn, su))
    out.append(_series("/input/applied", "lmpc.Input", t, fl.u, inn, iu))
    if fl.u_cmd is not None:
        out.append(_series("/input/commanded", "lmpc.Input", t, fl.u_cmd, inn, iu))
    out.append(_series("/input/reference", "lmpc.Input", t, fl.u_ref, inn, iu))
    for topic, x in (("/pose", fl.x_flown), ("/reference/pose", fl.x_ref)):
        p = _poses(topic, t, x, sn)
        if p is not None:
            out.append(p)
    tn = ["solve_s", "step_s", "iterations", "deadline_miss", "converged"]
    tschema = _record_schema("lmpc.Timing", tn, ["s", "s", "", "", ""],
                             {"iterations": "integer", "deadline_miss": "boolean", "converged": "boolean"})
    out.append(("/timing", tschema, [(float(t[k]), {
        "timestamp": _stamp(t[k]), "solve_s": _num(fl.solve_s[k]), "step_s": _num(fl.step_s[k]),
        "iterations": int(fl.iterations[k]), "deadline_miss": bool(fl.deadline_miss[k]),
        "converged": bool(fl.converged[k])}) for k in range(len(t))]))
    t_end = float(t[-1]) if len(t) else 0.0
    # the log's scalar summaries: a boolean as a boolean, a number through _num (NaN -> null)
    summary = {k: (bool(v) if isinstance(v, (bool, np.bool_)) else _num(v)) for k, v in sorted(fl.extra.items())
               if isinstance(v, (int, float, bool, np.integer, np.floating, np.bool_))}
    out.append(("/link", {"title": "lmpc.Summary", "type": "object"},
                [(t_end, {"timestamp": _stamp(t_end), **summary})]))
    t0 = float(t[0]) if len(t) else 0.0
    info = {"timestamp": _stamp(t0), "status": fl.status, "status_reason": fl.status_reason, "plant": fl.plant,
            "controller": fl.controller, "solver": fl.solver, "seed": int(fl.seed), "trial": int(fl.trial),
            "plan_sha256": fl.plan_sha256, "config_yaml": fl.config_yaml,
            "extra": {k: v for k, v in sorted(fl.extra.items()) if isinstance(v, str)}}  # acks, link_stats (JSON)
    out.append(("/flight", {"title": "lmpc.FlightInfo", "type": "object",
                            "properties": {k: {"type": "integer" if k in ("seed", "trial") else
                                               "object" if k == "extra" else "string"}
                                           for k in info if k != "timestamp"}}, [(t0, info)]))
    return out


def _plan_channels(plan) -> list:
    model = plan.model
    sn, su = list(model.state_names), list(model.state_units)
    inn, iu = list(model.input_names), list(model.input_units)
    return [_series("/plan/state", "lmpc.State", plan.t, plan.x, sn, su),
            _series("/plan/input", "lmpc.Input", plan.t, plan.u, inn, iu),
            _series("/plan/desired", "lmpc.State", plan.desired_t, plan.desired_x, sn, su)]


def _learned_channels(lr) -> list:
    K, nv = lr.v_mean.shape
    t = np.arange(K) * lr.Ts
    names = [f"v{j}" for j in range(nv)]
    std = np.sqrt(np.maximum(np.diagonal(lr.v_var, axis1=1, axis2=2), 0.0))
    return [_series("/learned/disturbance", "lmpc.Disturbance", t, lr.v_mean, names),
            _series("/learned/disturbance_std", "lmpc.Disturbance", t, std, names)]


def write_mcap(chans: list, out: str | Path) -> dict:
    """Write the channels to an MCAP file; {topic: message count}."""
    try:
        from mcap.writer import Writer
    except ImportError:
        raise ConfigError("lmpc export: the mcap format needs the mcap package: pip install mcap") from None
    counts = {}
    events = []
    with open(out, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="lmpc")
        schema_ids: dict[str, int] = {}
        for i, (topic, schema, msgs) in enumerate(chans):
            key = json.dumps(schema, sort_keys=True)
            if key not in schema_ids:
                schema_ids[key] = w.register_schema(name=schema.get("title", topic), encoding="jsonschema",
                                                    data=key.encode())
            cid = w.register_channel(topic=topic, message_encoding="json", schema_id=schema_ids[key])
            counts[topic] = len(msgs)
            for seq, (t, msg) in enumerate(msgs):
                events.append((int(round(t * 1e9)), i, seq, cid, msg))
        events.sort(key=lambda e: (e[0], e[1], e[2]))  # log-time order
        for ns, _, seq, cid, msg in events:
            w.add_message(channel_id=cid, log_time=ns, publish_time=ns, sequence=seq,
                          data=json.dumps(msg, allow_nan=False).encode())
        w.finish()
    return counts


def write_csv(chans: list, out: str | Path) -> dict:
    """One CSV row per time stamp: ``t`` then ``topic.field`` columns of the per-step channels."""
    rows: dict[float, dict] = {}
    cols: list[str] = []
    for topic, _, msgs in chans:
        if len(msgs) <= 1 or topic.endswith("pose"):
            continue
        for t, msg in msgs:
            row = rows.setdefault(t, {})
            for k, v in msg.items():
                if k == "timestamp":
                    continue
                col = f"{topic.lstrip('/').replace('/', '.')}.{k}"
                if col not in row and col not in cols:
                    cols.append(col)
                row[col] = "" if v is None else (int(v) if isinstance(v, bool) else v)
    with open(out, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", *cols])
        for t in sorted(rows):
            w.writerow([repr(t), *(rows[t].get(c, "") for c in cols)])
    return {"rows": len(rows), "columns": len(cols) + 1}


def export(path: str | Path, out: str | Path, fmt: str = "mcap") -> dict:
    """Export an artifact (see the module); returns what was written."""
    if fmt not in FORMATS:
        raise ConfigError(f"--format: expected one of {', '.join(FORMATS)}, got {fmt!r}")
    out = check_output(out, [path])
    chans = channels(path)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")  # atomic: a reader never sees half a file
    try:
        counts = write_mcap(chans, tmp) if fmt == "mcap" else write_csv(chans, tmp)
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return {"out": str(out), "format": fmt, **({"channels": counts} if fmt == "mcap" else counts)}
