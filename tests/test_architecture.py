"""The package's layers (docs/architecture.md): each module imports only downward.

Read from the source with :mod:`ast` (nothing is imported): every ``import`` of an
``lmpc_cli`` module, at module level or inside a function, is an edge of the import graph.
The tests check that

- every module of the package has a layer in :data:`LAYERS` (a new module must be placed);
- every edge goes to the same layer or a lower one, and the graph has no cycle;
- no ``lmpc_cli`` module is imported inside a function (imports hidden in functions hide
  the graph), and third-party packages are imported inside functions only when they are
  optional or heavy (:data:`LAZY_OK`).
"""

from __future__ import annotations

import ast
import fnmatch
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "lmpc_cli"

#: layer of each module (fnmatch patterns on the dotted name; first match wins)
LAYERS: list[tuple[str, int]] = [
    # 0 core: errors, validation, frames, the basis and its instants, linear models, figures
    ("lmpc_cli", 0), ("lmpc_cli.errors", 0), ("lmpc_cli.validate", 0), ("lmpc_cli.safe_yaml", 0),
    ("lmpc_cli.frames", 0), ("lmpc_cli.basis", 0), ("lmpc_cli.models", 0), ("lmpc_cli.metrics", 0),
    # 1 the QP of (28)/(41)
    ("lmpc_cli.problem", 1),
    # 2 solvers
    ("lmpc_cli.solvers", 2), ("lmpc_cli.solvers.*", 2),
    # 3 vehicles (parameters, linearization, simulator) and the wire protocol
    ("lmpc_cli.vehicles", 3), ("lmpc_cli.vehicles.*", 3), ("lmpc_cli.plants", 3), ("lmpc_cli.plants.*", 3),
    # 4 the schema: typed config (with the trajectory section), artifacts
    ("lmpc_cli.config", 4), ("lmpc_cli.artifacts", 4), ("lmpc_cli.trajectories", 4),
    # 5 planning and learning
    ("lmpc_cli.learn", 5), ("lmpc_cli.estimate", 5), ("lmpc_cli.generate", 5),
    # 6 control
    ("lmpc_cli.track", 6), ("lmpc_cli.controllers", 6), ("lmpc_cli.controllers.*", 6),
    ("lmpc_cli.codegen", 6), ("lmpc_cli.codegen.*", 6),
    # 7 flight: one step, the offline and the real-time loop
    ("lmpc_cli.flight", 7), ("lmpc_cli.fly", 7), ("lmpc_cli.realtime", 7), ("lmpc_cli.mavlink_flight", 7),
    # 8 application: stages, studies, plots, the command line
    ("lmpc_cli.sitl", 8), ("lmpc_cli.sitl_mavlink", 8), ("lmpc_cli.export", 8), ("lmpc_cli.stages", 8), ("lmpc_cli.compare", 8), ("lmpc_cli.bench", 8),
    ("lmpc_cli.plots", 8), ("lmpc_cli.plots.*", 8),
    ("lmpc_cli.sweep", 8), ("lmpc_cli.benchmarks", 8), ("lmpc_cli.benchmarks.*", 8), ("lmpc_cli.cli", 9), ("lmpc_cli.__main__", 9),
]

#: third-party packages that may be imported inside a function: optional (a missing one is an
#: error only when the feature is used) or heavy at start-up (seconds for ``lmpc --help``)
LAZY_OK = {"cvxpy", "osqp", "daqp", "numba", "matplotlib", "clarabel", "dask", "distributed", "pymavlink", "mcap"}


def _modules() -> dict[str, Path]:
    out = {}
    for p in sorted(PACKAGE.rglob("*.py")):
        parts = list(p.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


MODULES = _modules()


def layer_of(name: str) -> int | None:
    for pattern, layer in LAYERS:
        if fnmatch.fnmatchcase(name, pattern):
            return layer
    return None


def _imports(name: str, path: Path) -> list[tuple[str, bool, int]]:
    """(imported name, inside a function, line) of every import in a module; relative imports
    resolved, ``from pkg import mod`` resolved to the module when it is one."""
    tree = ast.parse(path.read_text(), str(path))
    pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = []

    def visit(node: ast.AST, in_func: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inner = in_func or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                out.extend((a.name, in_func, child.lineno) for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = pkg.split(".")[:len(pkg.split(".")) - (child.level - 1)]
                    mod = ".".join(base + ([child.module] if child.module else []))
                else:
                    mod = child.module or ""
                for a in child.names:
                    sub = f"{mod}.{a.name}"
                    out.append((sub if sub in MODULES else mod, in_func, child.lineno))
            visit(child, inner)

    visit(tree, False)
    return out


def _graph() -> dict[str, set[str]]:
    g = {}
    for name, path in MODULES.items():
        g[name] = {t for t, _, _ in _imports(name, path) if t in MODULES and t != name}
    return g


def test_every_module_has_a_layer():
    missing = [m for m in MODULES if layer_of(m) is None]
    assert not missing, f"modules without a layer in tests/test_architecture.py LAYERS: {missing}"


def test_imports_go_only_downward():
    bad = []
    for name, targets in _graph().items():
        for t in targets:
            if t == "lmpc_cli":
                continue  # the package's __init__ (its version) is below everything
            lt, ln = layer_of(t), layer_of(name)
            if lt is not None and ln is not None and lt > ln:
                bad.append(f"{name} (layer {ln}) imports {t} (layer {lt})")
    assert not bad, "\n".join(bad)


def test_no_import_cycles():
    g = _graph()
    state: dict[str, int] = {}
    cycles = []

    def dfs(v: str, stack: list[str]) -> None:
        state[v] = 1
        stack.append(v)
        for w in sorted(g[v]):
            if state.get(w) == 1:
                cycles.append(stack[stack.index(w):] + [w])
            elif w not in state:
                dfs(w, stack)
        stack.pop()
        state[v] = 2

    for v in sorted(g):
        if v not in state:
            dfs(v, [])
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_no_imports_hidden_in_functions():
    bad = []
    for name, path in MODULES.items():
        for target, in_func, line in _imports(name, path):
            if in_func and target.split(".")[0] not in LAZY_OK:
                bad.append(f"{path.relative_to(PACKAGE.parent)}:{line}: import {target} inside a function")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("source, expect", [
    ("import lmpc_cli.basis\n", [("lmpc_cli.basis", False)]),
    ("def f():\n    from . import basis\n", [("lmpc_cli.basis", True)]),
    ("from .errors import ConfigError\n", [("lmpc_cli.errors", False)]),
])
def test_the_checker_reads_imports(tmp_path, source, expect):
    """The reader above sees module-level and hidden, absolute and relative imports (else the
    checks would pass vacuously)."""
    p = tmp_path / "mod.py"
    p.write_text(source)
    assert [(t, f) for t, f, _ in _imports("lmpc_cli.mod", p)] == expect


def test_the_checker_finds_an_upward_import():
    assert layer_of("lmpc_cli.cli") > layer_of("lmpc_cli.basis")
    assert layer_of("lmpc_cli.solvers.gfdg") == 2 and layer_of("lmpc_cli.vehicles.point_mass") == 3
