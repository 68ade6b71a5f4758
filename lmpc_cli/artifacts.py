"""The HDF5 contract between the stages (docs/ARTIFACTS.md, schema version 1).

Three schemas: ``lmpc.plan`` (``lmpc generate``), ``lmpc.flight``
(``lmpc fly``) and ``lmpc.learned`` (``lmpc learn``). Every file carries the
root attributes ``schema``, ``schema_version``, ``lmpc_version``, ``config``
(the resolved configuration as YAML) and ``created`` (ISO 8601), and units as
dataset attributes. Files are written atomically: to a temporary file in the
target's directory, flushed, then renamed over the target, so a crash, a kill
or Ctrl-C never leaves a partial file under the real name. :func:`check_output`
refuses an output that is one of the command's inputs, or not a regular file
(a FIFO, a device, ``/proc/self/fd/1``), before any work; new files follow the
umask, like any other file a program writes.

Artifacts are data from elsewhere. The readers follow no indirection (soft,
external or user-defined links, external raw storage, virtual datasets, filter
plugins) and check every dataset's type, shape and declared size, and every
attribute's type, before reading any data; the total read from a file is
bounded too. A refusal is an :class:`ArtifactError` of one line naming the
file and the field (docs/ARTIFACTS.md, "What the readers refuse").
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import hashlib
import math
import os
import secrets
import stat
from pathlib import Path
from typing import Any, Iterable, Iterator

import h5py
import numpy as np
from h5py import h5d, h5l, h5z

from . import __version__
from .errors import ArtifactError, LmpcError, RunTimeFailure
from .models import LinearModel, make_model
from .safe_yaml import brief

SCHEMA_VERSION = 1
PLAN, FLIGHT, LEARNED = "lmpc.plan", "lmpc.flight", "lmpc.learned"

#: largest declared size of one dataset a reader loads, bytes (a 20 min flight: ~20 MB a dataset)
MAX_DATASET_BYTES = 256 * 2**20
#: largest declared size of all the datasets a reader loads from one file, bytes
MAX_READ_BYTES = 1024 * 2**20
#: largest attribute a reader loads (elements), and most attributes one object may have
MAX_ATTR_ELEMENTS = 100_000
MAX_ATTRS = 10_000
#: largest model dimension (n, m, nv) and basis size s a reader accepts (problem.make_basis: s <= 30)
MAX_DIM, MAX_S = 1000, 30
#: HDF5 filters a dataset may use: those built into HDF5 and h5py (no plugin is ever loaded)
SAFE_FILTERS = frozenset({h5z.FILTER_DEFLATE, h5z.FILTER_SHUFFLE, h5z.FILTER_FLETCHER32, h5z.FILTER_SZIP,
                          h5z.FILTER_NBIT, h5z.FILTER_SCALEOFFSET, h5z.FILTER_LZF})

#: exceptions h5py raises on damaged or unusual files (turned into ArtifactErrors here)
_H5_ERRORS = (OSError, KeyError, TypeError, ValueError, RuntimeError, UnicodeError, IndexError)


# ----------------------------------------------------------------------------- writing

_FILE_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
               (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
               (stat.S_ISSOCK, "a socket"))


def _kind_of(mode: int) -> str:
    return next((name for test, name in _FILE_KINDS if test(mode)), "not a regular file")


def check_output(path: str | Path, inputs: Iterable[str | Path | None] = ()) -> Path:
    """Check an output path before any work; return the path to write.

    Refused, each with a one-line :class:`ArtifactError` naming ``path``: a path on
    ``/proc``, ``/dev`` or ``/sys`` (``/proc/self/fd/1`` included), an existing path
    that is not a regular file (a directory, a FIFO, a device, a socket), the same
    file as one of ``inputs`` (through another spelling, a symbolic or a hard link
    too), and a folder that is not a directory or is not writable. A symbolic link
    to a file is written through: the returned path is the link's target, which the
    atomic writers replace, so the link stays.

    Parameters
    ----------
    path : the output (``-o``)
    inputs : the files the command reads (None entries are skipped)
    """
    where = str(path)
    p = Path(path)
    absolute = Path(os.path.abspath(p))
    real = Path(os.path.realpath(p))
    for q in (absolute, real):
        if len(q.parts) > 1 and q.parts[1] in ("proc", "dev", "sys"):
            raise ArtifactError(f"{where}: is on /{q.parts[1]}, not a regular file; give a file path for the output")
    try:
        st = os.stat(p)
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise ArtifactError(f"{where}: cannot be used as the output ({exc.strerror})") from None
    if st is not None:
        if not stat.S_ISREG(st.st_mode):
            raise ArtifactError(f"{where}: is {_kind_of(st.st_mode)}, not a regular file; "
                                "give a file path for the output")
        for inp in inputs:
            if inp is None:
                continue
            try:
                si = os.stat(inp)
            except OSError:
                continue
            if (si.st_dev, si.st_ino) == (st.st_dev, st.st_ino):
                same = "" if os.path.abspath(inp) == str(absolute) else f" (as {inp})"
                raise ArtifactError(f"{where}: is also an input of this command{same}; writing it would "
                                    "destroy the input: give another output path")
    folder = real.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        raise ArtifactError(f"{where}: {folder} is not a directory")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ArtifactError(f"{where}: folder {folder} is not writable")
    return real


def trial_dirs(run_dir: str | Path) -> list[tuple[int, Path]]:
    """The ``trial_K`` folders of a trial-loop run (``make trials``), sorted by K."""
    out = []
    for p in Path(run_dir).glob("trial_*"):
        if p.is_dir() and p.name[6:].isdigit():
            out.append((int(p.name[6:]), p))
    return sorted(out)


def _temp_next_to(path: Path) -> tuple[int, Path]:
    """A new file next to ``path`` (same file system, for the rename), created with mode
    0666 less the umask, as any file a program creates (``tempfile`` would give 0600)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
    while True:
        tmp = path.parent / f".{path.name}.{secrets.token_hex(6)}.tmp"
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue


@contextlib.contextmanager
def atomic_h5(path: str | Path, schema: str, config_yaml: str,
              inputs: Iterable[str | Path | None] = ()) -> Iterator[h5py.File]:
    """Open a temporary HDF5 file next to ``path``; rename it to ``path`` on success.

    ``path`` is checked by :func:`check_output` (against ``inputs``) first. On any
    exception (including KeyboardInterrupt) the temporary file is removed and an
    existing file at ``path`` is left untouched.
    """
    path = check_output(path, inputs)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _temp_next_to(path)
    os.close(fd)
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["schema"] = schema
            f.attrs["schema_version"] = SCHEMA_VERSION
            f.attrs["lmpc_version"] = __version__
            f.attrs["config"] = config_yaml
            f.attrs["created"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
            yield f
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError):  # disk full, quota, I/O error: name the file being written
            raise _write_failure(path, exc) from None
        raise


def json_default(o: Any) -> Any:
    """``json.dumps(default=...)`` for the figures the stages write: numpy scalars (booleans as
    true/false) and arrays, paths."""
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def write_text_atomic(path: str | Path, text: str, inputs: Iterable[str | Path | None] = ()) -> None:
    """Write a text file (a summary, a table) atomically: temporary file, then rename.

    ``path`` is checked by :func:`check_output` (against ``inputs``) first."""
    path = check_output(path, inputs)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _temp_next_to(path)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise _write_failure(path, exc) from None
        raise


def _write_failure(path: Path, exc: OSError) -> RunTimeFailure:
    """A failure to write ``path`` (disk full, quota, I/O error) as one line naming it (exit code 1)."""
    why = exc.strerror or brief(" ".join(str(exc).split()), 160)
    return RunTimeFailure(f"{path}: could not be written ({why}); nothing was written under this name")


def _ds(group: h5py.Group, name: str, data: Any, unit: str | None = None, **attrs: Any) -> h5py.Dataset:
    d = group.create_dataset(name, data=np.asarray(data))
    if unit is not None:
        d.attrs["unit"] = unit
    for k, v in attrs.items():
        d.attrs[k] = v
    return d


def sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes (identifies the plan flown, the flight learned from)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _write_model(f: h5py.File, model: LinearModel) -> None:
    g = f.create_group("model")
    _ds(g, "A", model.A, "1/s")
    _ds(g, "B", model.B)
    _ds(g, "G", model.G)
    _ds(g, "u_min", model.u_min, ",".join(model.input_units))
    _ds(g, "u_max", model.u_max, ",".join(model.input_units))
    _ds(g, "u_hover", model.u_hover, ",".join(model.input_units))
    g.attrs["state_names"] = list(model.state_names)
    g.attrs["input_names"] = list(model.input_names)
    g.attrs["state_units"] = list(model.state_units)
    g.attrs["input_units"] = list(model.input_units)
    g.attrs["name"] = model.name
    g.attrs["fingerprint"] = model.fingerprint()


# ----------------------------------------------------------------------------- reading: files


@contextlib.contextmanager
def _open(path: Path) -> Iterator[h5py.File]:
    """Open a regular file as HDF5 for reading. Inside, any failure of h5py that the
    checks below did not name becomes a one-line ArtifactError naming the file."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise ArtifactError(f"{path}: file not found") from None
    except OSError as exc:
        raise ArtifactError(f"{path}: cannot be read ({exc.strerror})") from None
    if stat.S_ISDIR(st.st_mode):
        raise ArtifactError(f"{path}: is a directory, expected an HDF5 file")
    if not stat.S_ISREG(st.st_mode):  # opening a FIFO would wait for a writer for ever
        raise ArtifactError(f"{path}: is {_kind_of(st.st_mode)}, expected an HDF5 file")
    try:
        f = h5py.File(path, "r")
    except _H5_ERRORS:
        raise ArtifactError(f"{path}: not a readable HDF5 file (truncated or not HDF5)") from None
    try:
        with f:
            yield f
    except LmpcError:
        raise
    except _H5_ERRORS as exc:
        raise ArtifactError(f"{path}: unreadable ({type(exc).__name__}: {brief(str(exc), 120)})") from None


def _schema(f: h5py.File, path: Path) -> str:
    found = _attr(f, "schema", path, "str", required=False)
    if found is None or not found.startswith("lmpc."):
        raise ArtifactError(f"{path}: not an lmpc artifact (no lmpc schema attribute)")
    return found


def schema_of(path: str | Path) -> str:
    """The schema of an lmpc artifact (``lmpc.plan``, ...).

    Raises :class:`ArtifactError` for a missing, non-regular (a FIFO, a device),
    unreadable (truncated, not HDF5) or foreign file (no lmpc schema attribute).
    """
    path = Path(path)
    with _open(path) as f:
        return _schema(f, path)


def _check_schema(f: h5py.File, path: Path, schema: str) -> None:
    found = _schema(f, path)
    if found != schema:
        raise ArtifactError(f"{path}: is an {found} file, expected {schema}")
    version = _attr(f, "schema_version", path, "int", required=False)
    version = -1 if version is None else version
    if version > SCHEMA_VERSION:
        raise ArtifactError(f"{path}: schema version {version} is newer than this lmpc "
                            f"({__version__}) reads (version {SCHEMA_VERSION}); upgrade lmpc")
    if version < 1:
        raise ArtifactError(f"{path}: invalid schema_version {version}")


@contextlib.contextmanager
def _artifact(path: Path, schema: str) -> Iterator[h5py.File]:
    """An artifact of ``schema``, open for the checked accessors below."""
    with _open(path) as f:
        _check_schema(f, path, schema)
        yield f


def open_artifact(path: str | Path, schema: str) -> h5py.File:
    """Open an artifact for reading after checking it is one of ours, of ``schema``.

    Raises :class:`ArtifactError` naming the problem: missing, not a regular file,
    not HDF5 or truncated, foreign (no lmpc schema), another schema, or a newer
    version. Read its content with the ``read_*`` functions, or with :func:`_get`
    and :func:`_attr`, which check before they read: plain h5py indexing follows
    links and external storage.
    """
    path = Path(path)
    with _artifact(path, schema):
        pass
    try:
        return h5py.File(path, "r")
    except _H5_ERRORS:
        raise ArtifactError(f"{path}: not a readable HDF5 file (truncated or not HDF5)") from None


# ----------------------------------------------------------------------------- reading: objects


def _full(g: h5py.Group, name: str) -> str:
    return f"{g.name.rstrip('/')}/{name}".lstrip("/")


def _child(g: h5py.Group, name: str, path: Path) -> h5py.HLObject | None:
    """Object ``name`` of ``g`` through a hard link, or None if absent. Soft, external and
    user-defined links are refused without being followed, wherever they point."""
    key = name.encode()
    try:
        if not g.id.links.exists(key):
            return None
        kind = g.id.links.get_info(key).type
    except _H5_ERRORS:
        raise ArtifactError(f"{path}: {_full(g, name)!r} cannot be read (damaged link)") from None
    if kind != h5l.TYPE_HARD:
        what = {h5l.TYPE_SOFT: "a soft link", h5l.TYPE_EXTERNAL: "an external link"}.get(kind, "a user-defined link")
        try:
            target = f" (to {brief(g.id.links.get_val(key), 80)})"
        except _H5_ERRORS:
            target = ""
        raise ArtifactError(f"{path}: {_full(g, name)!r} is {what}{target}; an artifact must hold its data "
                            "itself, not refer to other objects or files")
    try:
        return g[name]
    except _H5_ERRORS:
        raise ArtifactError(f"{path}: {_full(g, name)!r} is unreadable (truncated file?)") from None


def _group(f: h5py.Group, name: str, path: Path, required: bool = True) -> h5py.Group | None:
    """Group ``name`` of ``f`` (a hard link only); None if absent and not ``required``."""
    obj = _child(f, name, path)
    if obj is None and not required:
        return None
    if not isinstance(obj, h5py.Group):
        raise ArtifactError(f"{path}: missing group {_full(f, name)!r}")
    return obj


#: kinds of numbers a reader asks for: the numpy kinds accepted, and the words for messages
_KINDS = {"float": ("fiu", "real numbers"), "int": ("iu", "integers"), "bool": ("biu", "booleans")}
_AS = {"float": float, "int": np.int64, "bool": bool}


def _describe_dtype(dt: np.dtype) -> str:
    if h5py.check_string_dtype(dt) is not None:
        return "strings"
    if dt.fields is not None:
        return "a compound type"
    if dt.subdtype is not None:
        return "an array type"
    if dt.kind == "O":
        return "objects (references or variable-length data)"
    return {"b": "booleans", "c": "complex numbers", "f": f"float{8 * dt.itemsize}",
            "i": f"int{8 * dt.itemsize}", "u": f"uint{8 * dt.itemsize}"}.get(dt.kind, f"type {dt.str}")


def _numeric(dt: np.dtype, kinds: str) -> bool:
    return (dt.kind in kinds and dt.fields is None and dt.subdtype is None and dt.itemsize <= 8
            and h5py.check_string_dtype(dt) is None)


def _dataset(g: h5py.Group, name: str, path: Path, shape: tuple | None = None, kind: str = "float",
             required: bool = True) -> h5py.Dataset | None:
    """Dataset ``name`` of ``g``, checked without reading any of its data.

    Refused: a link other than a hard one, external raw storage, a virtual dataset, a
    filter not built in (:data:`SAFE_FILTERS`), a type other than ``kind`` (``float``:
    integers or floats; ``int``: integers; ``bool``: booleans or integers) of at most
    8 bytes, a shape other than ``shape`` (None entries: any size), a declared size
    above :data:`MAX_DATASET_BYTES`, data declared but never stored. Errors name the
    dataset by its path in the file (``desired/x``). None if absent and not ``required``.
    """
    full = _full(g, name)
    d = _child(g, name, path)
    if d is None:
        if not required:
            return None
        raise ArtifactError(f"{path}: missing dataset {full!r}")
    if not isinstance(d, h5py.Dataset):
        raise ArtifactError(f"{path}: {full!r} is a {type(d).__name__.lower()}, expected a dataset")
    try:
        dcpl = d.id.get_create_plist()
        layout, n_external = dcpl.get_layout(), dcpl.get_external_count()
        filters = [dcpl.get_filter(i)[0] for i in range(dcpl.get_nfilters())]
        dt, dshape = d.dtype, d.shape
    except _H5_ERRORS:
        raise ArtifactError(f"{path}: dataset {full!r} is unreadable (damaged or unsupported layout)") from None
    if layout == h5d.VIRTUAL:
        raise ArtifactError(f"{path}: dataset {full!r} is a virtual dataset (it maps data of other files); "
                            "an artifact must hold its data itself")
    if n_external:
        raise ArtifactError(f"{path}: dataset {full!r} keeps its data in external files; an artifact must "
                            "hold its data itself")
    bad = [c for c in filters if c not in SAFE_FILTERS]
    if bad:
        raise ArtifactError(f"{path}: dataset {full!r} uses HDF5 filter {bad[0]}, which is not built in")
    kinds, what = _KINDS[kind]
    if not _numeric(dt, kinds):
        raise ArtifactError(f"{path}: dataset {full!r} holds {_describe_dtype(dt)}, expected {what}")
    if dshape is None:
        raise ArtifactError(f"{path}: dataset {full!r} is empty (null dataspace), expected {what}")
    if shape is not None:
        ok = len(dshape) == len(shape) and all(e is None or e == a for e, a in zip(shape, dshape))
        if not ok:
            want = ", ".join("*" if e is None else str(e) for e in shape)
            raise ArtifactError(f"{path}: dataset {full!r} has shape {dshape}, expected ({want})")
    nbytes = math.prod(dshape) * dt.itemsize
    if nbytes > MAX_DATASET_BYTES:
        raise ArtifactError(f"{path}: dataset {full!r} declares shape {dshape} ({nbytes / 2**20:.0f} MiB), "
                            f"more than the {MAX_DATASET_BYTES // 2**20} MiB a reader loads")
    if nbytes and layout != h5d.COMPACT:
        try:
            stored = d.id.get_storage_size()
        except _H5_ERRORS:
            stored = 0
        if stored == 0 or (not filters and stored < nbytes):
            raise ArtifactError(f"{path}: dataset {full!r} declares {nbytes} bytes but stores {stored} "
                                "(data never written)")
    return d


def _budget(path: Path, datasets: Iterable[h5py.Dataset | None]) -> None:
    """Refuse a file whose checked datasets declare more than MAX_READ_BYTES in all."""
    total = sum(math.prod(d.shape) * d.dtype.itemsize for d in datasets if d is not None)
    if total > MAX_READ_BYTES:
        raise ArtifactError(f"{path}: its datasets declare {total / 2**20:.0f} MiB in all, more than the "
                            f"{MAX_READ_BYTES // 2**20} MiB a reader loads")


def _load(d: h5py.Dataset, path: Path, kind: str = "float") -> np.ndarray:
    """The data of a dataset checked by :func:`_dataset`, as float (``kind='int'``: int64, ``'bool'``)."""
    try:
        return np.asarray(d[()]).astype(_AS[kind])
    except _H5_ERRORS:
        raise ArtifactError(f"{path}: dataset {d.name.lstrip('/')!r} is unreadable (truncated file?)") from None


def _get(f: h5py.Group, name: str, path: Path, shape: tuple | None = None, kind: str = "float") -> np.ndarray:
    """Dataset ``name`` of group ``f``, checked by :func:`_dataset`, then read (see :func:`_load`)."""
    return _load(_dataset(f, name, path, shape, kind), path, kind)


_WANT = {"str": "a string", "strs": "a list of strings", "int": "an integer", "float": "a real number",
         "bool": "a boolean", "value": "numbers, booleans or strings"}


def _attr(obj: h5py.HLObject, name: str, path: Path, kind: str = "str", required: bool = True) -> Any:
    """Attribute ``name`` of ``obj`` as ``kind``, its type and shape checked before it is read.

    kind : ``str``, ``int`` (integer types only), ``float`` (integer or float types),
        ``bool`` (one value each); ``strs`` (a list of strings); ``value`` (numbers,
        booleans, strings, or small arrays of them, as h5py gives them, strings as str)
    required : if False, a missing attribute gives None
    Errors name the attribute and the object: ``attribute 's' of /basis``.
    """
    where = f"attribute {name!r} of {obj.name}"
    try:
        present = name in obj.attrs
        if present:
            aid = obj.attrs.get_id(name)
            dt, shape = aid.dtype, aid.shape
    except _H5_ERRORS:
        raise ArtifactError(f"{path}: {where} is unreadable") from None
    if not present:
        if required:
            raise ArtifactError(f"{path}: missing attribute {name!r} on {obj.name}")
        return None
    want = _WANT[kind]
    if shape is None:
        raise ArtifactError(f"{path}: {where} is empty (null dataspace), expected {want}")
    size = math.prod(shape)
    if size > MAX_ATTR_ELEMENTS or (kind not in ("strs", "value") and size != 1) \
            or (kind == "strs" and len(shape) > 1):
        raise ArtifactError(f"{path}: {where} has shape {shape}, expected {want}")
    is_str = h5py.check_string_dtype(dt) is not None
    ok = {"str": is_str, "strs": is_str, "int": _numeric(dt, "iu"), "float": _numeric(dt, "fiu"),
          "bool": _numeric(dt, "biu"), "value": is_str or _numeric(dt, "fiub")}[kind]
    if not ok:
        raise ArtifactError(f"{path}: {where} holds {_describe_dtype(dt)}, expected {want}")
    try:
        v = obj.attrs[name]
        if is_str:
            v = _decode(v)
    except _H5_ERRORS:
        raise ArtifactError(f"{path}: {where} is unreadable or not UTF-8 text") from None
    if kind == "value":
        return v
    if kind == "strs":
        return [v] if isinstance(v, str) else [str(x) for x in np.asarray(v, dtype=object).reshape(-1)]
    v = np.asarray(v).reshape(()).item()
    if kind == "bool" and v not in (0, 1):
        raise ArtifactError(f"{path}: {where} is {brief(v)}, expected a boolean")
    return {"str": str, "int": int, "float": float, "bool": bool}[kind](v)


def _decode(v: Any) -> Any:
    """The strings of an attribute as str (h5py gives bytes for fixed-length and ASCII strings)."""
    if isinstance(v, (bytes, np.bytes_)):
        return bytes(v).decode("utf-8")
    if isinstance(v, np.ndarray):
        return np.array([_decode(x) for x in v.reshape(-1)], dtype=object).reshape(v.shape)
    return str(v)


def _attrs(obj: h5py.HLObject, path: Path, skip: Iterable[str] = (), kinds: dict[str, str] | None = None) -> dict:
    """Every attribute of ``obj`` but ``skip``, each read by :func:`_attr` as
    ``kinds.get(name, 'value')``."""
    kinds = kinds or {}
    try:
        count = len(obj.attrs)
        names = list(obj.attrs.keys()) if count <= MAX_ATTRS else []
    except _H5_ERRORS:
        raise ArtifactError(f"{path}: the attributes of {obj.name} are unreadable") from None
    if count > MAX_ATTRS:
        raise ArtifactError(f"{path}: {obj.name} has {count} attributes, more than {MAX_ATTRS}")
    skip = set(skip)
    return {k: _attr(obj, k, path, kinds.get(k, "value")) for k in names if k not in skip}


def _check_finite(path: Path, **arrays: np.ndarray) -> None:
    for name, arr in arrays.items():
        if not np.all(np.isfinite(arr)):
            raise ArtifactError(f"{path}: {name.replace('__', '/')} contains NaN or infinite values")


def _check_positive(path: Path, where: str, value: float, zero: bool = False) -> None:
    if not (math.isfinite(value) and (value > 0 or (zero and value == 0))):
        raise ArtifactError(f"{path}: {where} is {brief(value)}, expected a {'non-negative' if zero else 'positive'} "
                            "finite number")


def _check_count(path: Path, where: str, value: int, low: int, high: int | None = None) -> None:
    if value < low or (high is not None and value > high):
        rng = f"{low} to {high}" if high is not None else f"at least {low}"
        raise ArtifactError(f"{path}: {where} is {value}, expected {rng}")


# ----------------------------------------------------------------------------- reading: other HDF5 files


@contextlib.contextmanager
def open_hdf5(path: str | Path) -> Iterator[h5py.File]:
    """Any HDF5 file from elsewhere (a trajectory file, ...), open for :func:`read_dataset`.

    The file must be a regular file and readable HDF5; h5py failures inside become a
    one-line :class:`ArtifactError` naming the file.
    """
    with _open(Path(path)) as f:
        yield f


def read_dataset(g: h5py.Group, name: str, path: str | Path, shape: tuple | None = None, kind: str = "float",
                 required: bool = True) -> np.ndarray | None:
    """Dataset ``name`` of group ``g`` of a file opened by :func:`open_hdf5`, with the
    artifact readers' refusals (links, external storage, virtual datasets, types, shape,
    declared size; see :func:`_dataset`), then read as float (``kind``: ``int``, ``bool``).
    None if absent and not ``required``."""
    d = _dataset(g, name, Path(path), shape, kind, required)
    return None if d is None else _load(d, Path(path), kind)


def dataset_names(g: h5py.Group, path: str | Path) -> list[str]:
    """Names of the members of ``g`` (no link is followed: refusals come with the reads)."""
    try:
        return [n.decode() if isinstance(n, bytes) else str(n) for n in g.keys()]
    except _H5_ERRORS:
        raise ArtifactError(f"{path}: the members of {g.name} are unreadable") from None


# ----------------------------------------------------------------------------- reading: the model


def _model_datasets(f: h5py.Group, path: Path) -> dict[str, h5py.Dataset]:
    """The model group's datasets, checked (types, consistent shapes, sizes), not yet read."""
    g = _group(f, "model", path)
    A = _dataset(g, "A", path, (None, None))
    n = A.shape[0]
    _check_count(path, "model/A's number of states", n, 1, MAX_DIM)
    A = _dataset(g, "A", path, (n, n))
    B = _dataset(g, "B", path, (n, None))
    G = _dataset(g, "G", path, (n, None))
    m = B.shape[1]
    _check_count(path, "model/B's number of inputs", m, 1, MAX_DIM)
    _check_count(path, "model/G's number of disturbances", G.shape[1], 1, MAX_DIM)
    return {"A": A, "B": B, "G": G, **{k: _dataset(g, k, path, (m,)) for k in ("u_min", "u_max", "u_hover")}}


def _read_model(f: h5py.File, path: Path, ds: dict[str, h5py.Dataset] | None = None) -> LinearModel:
    """The model group (datasets checked by :func:`_model_datasets` if not given)."""
    ds = _model_datasets(f, path) if ds is None else ds
    g = _group(f, "model", path)
    names = {k: _attr(g, k, path, "strs", required=k in ("state_names", "input_names"))
             for k in ("state_names", "input_names", "state_units", "input_units")}
    name = _attr(g, "name", path, "str", required=False)
    a = {k: _load(d, path) for k, d in ds.items()}
    return make_model(a["A"], a["B"], a["u_min"], a["u_max"], G=a["G"], u_hover=a["u_hover"], **names,
                      name="linear" if name is None else name, where=f"{path}: model")


# ----------------------------------------------------------------------------- plan


@dataclasses.dataclass(frozen=True)
class Plan:
    """The content of an ``lmpc.plan`` file (see docs/ARTIFACTS.md).

    eta_x (N, n s), eta_u (N, m s), eta_v (N, nv s), x_b (N, n): per interval;
    t (K,), x (K, n), u (K, m): the plan sampled every Ts;
    desired_t (K,), desired_x (K, n) with NaN where unspecified;
    desired_weight (n,): diagonal of Q-bar.
    """

    model: LinearModel
    s: int
    lam: float
    t_constraints: np.ndarray
    t_constraints_rule: str
    T: float
    N_pred: int
    Ts: float
    eta_x: np.ndarray
    eta_u: np.ndarray
    eta_v: np.ndarray
    x_b: np.ndarray
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    desired_t: np.ndarray
    desired_x: np.ndarray
    desired_weight: np.ndarray
    config_yaml: str
    stats: dict = dataclasses.field(default_factory=dict)

    @property
    def N(self) -> int:
        return self.eta_x.shape[0]


def write_plan(path: str | Path, plan: Plan, inputs: Iterable[str | Path | None] = ()) -> None:
    """Write an ``lmpc.plan`` file atomically (``path`` checked against ``inputs``, :func:`check_output`)."""
    with atomic_h5(path, PLAN, plan.config_yaml, inputs) as f:
        _write_model(f, plan.model)
        g = f.create_group("basis")
        g.attrs["s"] = plan.s
        g.attrs["lambda"] = plan.lam
        g.attrs["t_constraints_rule"] = plan.t_constraints_rule
        _ds(g, "t_constraints", plan.t_constraints, "s")
        g = f.create_group("plan")
        g.attrs["T"] = plan.T
        g.attrs["N_pred"] = plan.N_pred
        g.attrs["Ts"] = plan.Ts
        _ds(g, "eta_x", plan.eta_x, description="eta_x,ref,j of (19), state-major per (1)")
        _ds(g, "eta_u", plan.eta_u, description="eta_u,ref,j of (19)")
        _ds(g, "eta_v", plan.eta_v, description="disturbance coefficients of (40) at each interval's start")
        _ds(g, "x_b", plan.x_b, ",".join(plan.model.state_units))
        _ds(g, "t", plan.t, "s")
        _ds(g, "x", plan.x, ",".join(plan.model.state_units))
        _ds(g, "u", plan.u, ",".join(plan.model.input_units), description="deviation from hover")
        st = g.create_group("stats")
        for k, v in plan.stats.items():
            st.attrs[k] = v
        g = f.create_group("desired")
        _ds(g, "t", plan.desired_t, "s")
        _ds(g, "x", plan.desired_x, ",".join(plan.model.state_units), description="NaN: not specified")
        _ds(g, "weight", plan.desired_weight, description="diagonal of Q-bar")


#: types of the plan/stats attributes that readers use (others: any plain value)
PLAN_STATS_KINDS = {**{k: "float" for k in (
    "dynamics_residual", "state_continuity", "input_continuity", "box_violation_instants",
    "box_violation_between", "sampling_error", "rms_xy_task_m", "max_xy_task_m", "rms_xy_all_m",
    "generation_time_s", "beta", "t_task_start", "t_task_end")},
    "intervals_with_active_box": "int", "learned": "bool", "rms_fit_states": "str"}


def read_plan(path: str | Path) -> Plan:
    """Read and check an ``lmpc.plan`` file (types, shapes and sizes before the data; finiteness)."""
    path = Path(path)
    with _artifact(path, PLAN) as f:
        mds = _model_datasets(f, path)
        n, m, nv = mds["A"].shape[0], mds["B"].shape[1], mds["G"].shape[1]
        b = _group(f, "basis", path)
        s = _attr(b, "s", path, "int")
        _check_count(path, "attribute 's' of /basis", s, 1, MAX_S)
        lam = _attr(b, "lambda", path, "float")
        rule = _attr(b, "t_constraints_rule", path, "str", required=False)
        p = _group(f, "plan", path)
        T, N_pred, Ts = _attr(p, "T", path, "float"), _attr(p, "N_pred", path, "int"), _attr(p, "Ts", path, "float")
        for where, v in (("'lambda' of /basis", lam), ("'T' of /plan", T), ("'Ts' of /plan", Ts)):
            _check_positive(path, f"attribute {where}", v)
        _check_count(path, "attribute 'N_pred' of /plan", N_pred, 1)
        d = _group(f, "desired", path)
        ds = {"t_c": _dataset(b, "t_constraints", path, (None,)), "eta_x": _dataset(p, "eta_x", path, (None, n * s))}
        N = ds["eta_x"].shape[0]
        ds.update(eta_u=_dataset(p, "eta_u", path, (N, m * s)), eta_v=_dataset(p, "eta_v", path, (N, nv * s)),
                  x_b=_dataset(p, "x_b", path, (N, n)), t=_dataset(p, "t", path, (None,)))
        K = ds["t"].shape[0]
        ds.update(x=_dataset(p, "x", path, (K, n)), u=_dataset(p, "u", path, (K, m)),
                  dt=_dataset(d, "t", path, (None,)))
        ds.update(dx=_dataset(d, "x", path, (ds["dt"].shape[0], n)), dw=_dataset(d, "weight", path, (n,)))
        if N < 1 or K < 2:
            raise ArtifactError(f"{path}: plan attributes are inconsistent (N={N}, K={K}, T={T}, Ts={Ts})")
        _budget(path, [*mds.values(), *ds.values()])
        st = _group(p, "stats", path, required=False)
        stats = _attrs(st, path, kinds=PLAN_STATS_KINDS) if st is not None else {}
        config_yaml = _attr(f, "config", path, "str")
        model = _read_model(f, path, mds)
        a = {k: _load(v, path) for k, v in ds.items()}
    _check_finite(path, plan__eta_x=a["eta_x"], plan__eta_u=a["eta_u"], plan__eta_v=a["eta_v"],
                  plan__x_b=a["x_b"], plan__x=a["x"], plan__u=a["u"], plan__t=a["t"],
                  basis__t_constraints=a["t_c"])
    return Plan(model, s, lam, a["t_c"], rule or "explicit", T, N_pred, Ts, a["eta_x"], a["eta_u"], a["eta_v"],
                a["x_b"], a["t"], a["x"], a["u"], a["dt"], a["dx"], a["dw"], config_yaml, stats)


# ----------------------------------------------------------------------------- flight


@dataclasses.dataclass
class Flight:
    """The content of an ``lmpc.flight`` file (see docs/ARTIFACTS.md)."""

    plan_sha256: str
    plant: str
    controller: str
    solver: str
    seed: int
    trial: int
    status: str
    status_reason: str
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    x_ref: np.ndarray
    u_ref: np.ndarray
    x_true: np.ndarray | None
    solve_s: np.ndarray
    iterations: np.ndarray
    step_s: np.ndarray
    deadline_miss: np.ndarray
    converged: np.ndarray
    config_yaml: str
    model: LinearModel | None = None
    extra: dict = dataclasses.field(default_factory=dict)
    #: (K, m) the controller's first input before clipping (deviation from hover); None for a
    #: log written before the dataset ``u_commanded`` existed
    u_cmd: np.ndarray | None = None

    @property
    def n_nonconverged(self) -> int:
        return int(np.sum(~self.converged))

    @property
    def x_flown(self) -> np.ndarray:
        """(K, n) the states flown: ``x_true`` when recorded (simulated plants), else the estimate ``x``."""
        return self.x_true if self.x_true is not None else self.x


def write_flight(path: str | Path, fl: Flight, model: LinearModel,
                 inputs: Iterable[str | Path | None] = ()) -> None:
    """Write an ``lmpc.flight`` file atomically (``path`` checked against ``inputs``, :func:`check_output`)."""
    with atomic_h5(path, FLIGHT, fl.config_yaml, inputs) as f:
        for k in ("plan_sha256", "plant", "controller", "solver", "status", "status_reason"):
            f.attrs[k] = str(getattr(fl, k))
        f.attrs["seed"] = int(fl.seed)
        f.attrs["trial"] = int(fl.trial)
        f.attrs["n_nonconverged"] = fl.n_nonconverged
        for k, v in fl.extra.items():
            f.attrs[k] = v
        units_x = ",".join(model.state_units)
        units_u = ",".join(model.input_units)
        _ds(f, "t", fl.t, "s")
        _ds(f, "x", fl.x, units_x, description="state estimate used by the controller (absolute)")
        _ds(f, "u", fl.u, units_u, description="input deviation from hover applied")
        if fl.u_cmd is not None:
            _ds(f, "u_commanded", fl.u_cmd, units_u,
                description="the controller's first input before clipping, deviation from hover")
        _ds(f, "x_ref", fl.x_ref, units_x)
        _ds(f, "u_ref", fl.u_ref, units_u)
        if fl.x_true is not None:
            _ds(f, "x_true", fl.x_true, units_x, description="true state (simulated plant)")
        _ds(f, "converged", fl.converged.astype(bool))
        g = f.create_group("timing")
        _ds(g, "solve_s", fl.solve_s, "s")
        _ds(g, "iterations", fl.iterations.astype(np.int64))
        _ds(g, "step_s", fl.step_s, "s")
        _ds(g, "deadline_miss", fl.deadline_miss.astype(bool))
        _write_model(f, model)


_FLIGHT_ROOT = {"schema", "schema_version", "lmpc_version", "config", "created", "plan_sha256", "plant",
                "controller", "solver", "status", "status_reason", "seed", "trial", "n_nonconverged"}


def read_flight(path: str | Path) -> Flight:
    """Read and check an ``lmpc.flight`` file (types, shapes and sizes before the data)."""
    path = Path(path)
    with _artifact(path, FLIGHT) as f:
        attrs = {k: _attr(f, k, path, "str") for k in ("plan_sha256", "plant", "controller", "solver", "status",
                                                       "status_reason")}
        seed, trial = _attr(f, "seed", path, "int"), _attr(f, "trial", path, "int")
        has_model = _child(f, "model", path) is not None
        mds = _model_datasets(f, path) if has_model else {}
        ds = {"t": _dataset(f, "t", path, (None,))}
        K = ds["t"].shape[0]
        n = mds["A"].shape[0] if has_model else None
        m = mds["B"].shape[1] if has_model else None
        ds["x"] = _dataset(f, "x", path, (K, n))
        ds["u"] = _dataset(f, "u", path, (K, m))
        n, m = ds["x"].shape[1], ds["u"].shape[1]
        ds.update(x_ref=_dataset(f, "x_ref", path, (K, n)), u_ref=_dataset(f, "u_ref", path, (K, m)),
                  x_true=_dataset(f, "x_true", path, (K, n), required=False),
                  u_cmd=_dataset(f, "u_commanded", path, (K, m), required=False))
        g = _group(f, "timing", path)
        ds.update(solve_s=_dataset(g, "solve_s", path, (K,)), iterations=_dataset(g, "iterations", path, (K,), "int"),
                  step_s=_dataset(g, "step_s", path, (K,)),
                  deadline_miss=_dataset(g, "deadline_miss", path, (K,), "bool"),
                  converged=_dataset(f, "converged", path, (K,), "bool", required=False))
        _budget(path, [*mds.values(), *ds.values()])
        model = _read_model(f, path, mds) if has_model else None
        config_yaml = _attr(f, "config", path, "str")
        extra = _attrs(f, path, skip=_FLIGHT_ROOT)
        kinds = {"iterations": "int", "deadline_miss": "bool", "converged": "bool"}
        a = {k: (_load(v, path, kinds.get(k, "float")) if v is not None else None) for k, v in ds.items()}
    conv = a["converged"] if a["converged"] is not None else np.ones(K, bool)
    return Flight(attrs["plan_sha256"], attrs["plant"], attrs["controller"], attrs["solver"], seed, trial,
                  attrs["status"], attrs["status_reason"], a["t"], a["x"], a["u"], a["x_ref"], a["u_ref"],
                  a["x_true"], a["solve_s"], a["iterations"], a["step_s"], a["deadline_miss"], conv, config_yaml,
                  model, extra, a["u_cmd"])


# ----------------------------------------------------------------------------- learned


@dataclasses.dataclass(frozen=True)
class Learned:
    """The content of an ``lmpc.learned`` file (see docs/ARTIFACTS.md)."""

    trial: int
    T_v: float
    r: float
    flight_sha256: str
    G: np.ndarray
    v_mean: np.ndarray
    v_var: np.ndarray
    eta_v: np.ndarray
    s: int
    lam: float
    Ts: float
    model_fingerprint: str
    config_yaml: str
    trajectory_key: str = ""


def write_learned(path: str | Path, lr: Learned, inputs: Iterable[str | Path | None] = ()) -> None:
    """Write an ``lmpc.learned`` file atomically (``path`` checked against ``inputs``, :func:`check_output`)."""
    with atomic_h5(path, LEARNED, lr.config_yaml, inputs) as f:
        f.attrs["trial"] = int(lr.trial)
        f.attrs["T_v"] = float(lr.T_v)
        f.attrs["r"] = float(lr.r)
        f.attrs["flight_sha256"] = lr.flight_sha256
        f.attrs["s"] = int(lr.s)
        f.attrs["lambda"] = float(lr.lam)
        f.attrs["Ts"] = float(lr.Ts)
        f.attrs["model_fingerprint"] = lr.model_fingerprint
        f.attrs["trajectory_key"] = lr.trajectory_key
        g = f.create_group("model")
        _ds(g, "G", lr.G)
        g = f.create_group("kf")
        _ds(g, "v_mean", lr.v_mean, description="posterior mean of v[k], eq. (36)")
        _ds(g, "v_var", lr.v_var, description="posterior covariance of v[k], eq. (35)")
        _ds(f, "eta_v", lr.eta_v, description="fitted coefficients per piece of length T_v, eq. (38)")


def read_learned(path: str | Path) -> Learned:
    """Read and check an ``lmpc.learned`` file (types, shapes and sizes before the data; finiteness)."""
    path = Path(path)
    with _artifact(path, LEARNED) as f:
        trial = _attr(f, "trial", path, "int")
        _check_count(path, "attribute 'trial' of /", trial, 1)
        T_v, r = _attr(f, "T_v", path, "float"), _attr(f, "r", path, "float")
        lam, Ts = _attr(f, "lambda", path, "float"), _attr(f, "Ts", path, "float")
        for where, v in (("T_v", T_v), ("lambda", lam), ("Ts", Ts)):
            _check_positive(path, f"attribute {where!r} of /", v)
        _check_positive(path, "attribute 'r' of /", r, zero=True)
        s = _attr(f, "s", path, "int")
        _check_count(path, "attribute 's' of /", s, 1, MAX_S)
        sha = _attr(f, "flight_sha256", path, "str")
        fp = _attr(f, "model_fingerprint", path, "str")
        key = _attr(f, "trajectory_key", path, "str", required=False) or ""
        G = _dataset(_group(f, "model", path), "G", path, (None, None))
        n, nv = G.shape
        _check_count(path, "model/G's number of states", n, 1, MAX_DIM)
        _check_count(path, "model/G's number of disturbances", nv, 1, MAX_DIM)
        kf = _group(f, "kf", path)
        v_mean = _dataset(kf, "v_mean", path, (None, nv))
        v_var = _dataset(kf, "v_var", path, (v_mean.shape[0], nv, nv))
        eta_v = _dataset(f, "eta_v", path, (None, nv * s))
        _budget(path, [G, v_mean, v_var, eta_v])
        config_yaml = _attr(f, "config", path, "str")
        G, v_mean, v_var, eta_v = (_load(d, path) for d in (G, v_mean, v_var, eta_v))
    _check_finite(path, kf__v_mean=v_mean, kf__v_var=v_var, eta_v=eta_v)
    return Learned(trial, T_v, r, sha, G, v_mean, v_var, eta_v, s, lam, Ts, fp, config_yaml, key)
