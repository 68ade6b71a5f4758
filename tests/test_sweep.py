"""``lmpc sweep`` (lmpc_cli.sweep): the sweep file's validation, run ids, runs on Dask.

The runs here are small (two trials of a 2.1 s circle, the lqr and pmpc controllers) on
a Dask cluster started as a user would start one: ``dask scheduler`` and ``dask worker``
processes on 127.0.0.1 (the module's fixture). A worker is killed mid-run, the whole sweep
(a LocalCluster, the default) is killed and rerun, and reruns skip the finished runs.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

pytest.importorskip("distributed")

from distributed import Client  # noqa: E402

from lmpc_cli import sweep as sw  # noqa: E402
from lmpc_cli.errors import ConfigError  # noqa: E402
from tests.helpers import CONFIGS, ROOT  # noqa: E402

#: the short task of these tests: a 1.5 s circle between 0.3 s leads (210 steps at 100 Hz)
SHORT = {"kind": "circle", "diameter": 0.2, "period": 1.5, "lead_in": 0.3, "lead_out": 0.3}


def write_sweep(path: Path, body: str, base: Path = CONFIGS / "circle.yaml") -> Path:
    path.write_text(f"base: {base}\n" + textwrap.dedent(body))
    return path


def small_sweep(path: Path, grid: str = "simulation.disturbance_scale: [0.5, 1.0]",
                controllers: str = "[lqr, pmpc]", extra: str = "") -> Path:
    return write_sweep(path, f"trials: 2\ncontrollers: {controllers}\n"
                             f"set:\n  trajectory: {json.dumps(SHORT)}\n{extra}grid:\n  {grid}\n")


# ----------------------------------------------------------------------------- the sweep file


BAD = [
    ("grids: {seed: [1]}", "unknown key 'grids'"),
    ("grid: {simulation.disturbanc_scale: [1.0]}", "simulation: unknown key 'disturbanc_scale'"),
    ("grid: {seed: []}", "grid.seed: empty list"),
    ("grid: {}", "grid: empty"),
    ("trials: 2", "nothing to sweep"),
    ("grid: {simulation.disturbance_scale: [1.0, -1.0]}",
     "run simulation.disturbance_scale=-1.0: " + str(CONFIGS / "circle.yaml") + ": simulation.disturbance_scale"),
    ("grid: {controller.s: [3]}", "controller.s: the online basis must be at least basis.s = 5"),
    ("grid: {trajectory.period: [-2]}", "trajectory.period: must be positive"),
    ("grid: {foo.bar: [1]}", "unknown section 'foo'"),
    ("grid: {seed.x: [1]}", "grid.seed.x: seed is not a mapping"),
    ("grid: {seed: [0, 0]}", "are the same configuration"),
    ("controllers: [pmpc, mpc]\ngrid: {seed: [0]}", "controllers: 'mpc' is not one of"),
    ("trials: 0\ngrid: {seed: [0]}", "trials: expected an integer"),
    ("plant: udp://127.0.0.1:1\ngrid: {seed: [0]}", "plant: expected 'sim' or 'linear'"),
    ("set: {trajectory: {kind: circle}}\ngrid: {trajectory.period: [2.0]}", "overlaps set.trajectory"),
    ("samples: {count: 2, keys: {seed: {normal: [0, 1]}}}", "samples.keys.seed: expected one of"),
    ("samples: {count: 0, keys: {seed: {integers: [0, 3]}}}", "samples.count"),
    ("samples: {count: 2, keys: {learning.r: {loguniform: [0, 1]}}}", "samples.keys.learning.r.loguniform"),
]


@pytest.mark.parametrize("body, expected", BAD, ids=[b[1][:40] for b in BAD])
def test_bad_sweep_files_are_one_line_errors_before_anything_runs(tmp_path, body, expected):
    path = write_sweep(tmp_path / "bad.yaml", body + "\n")
    with pytest.raises(ConfigError) as exc:
        sw.load_sweep(path)
    msg = str(exc.value)
    assert expected in msg and msg.startswith(str(path)) and "\n" not in msg
    out = tmp_path / "out"
    with pytest.raises(ConfigError):
        sw.run_sweep(path, out)  # refused before a cluster is started or a folder made
    assert not out.exists()


def test_missing_base_and_unreadable_files(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        sw.load_sweep(tmp_path / "none.yaml")
    p = tmp_path / "s.yaml"
    p.write_text("base: nowhere.yaml\ngrid: {seed: [0]}\n")
    with pytest.raises(ConfigError, match=r"s.yaml: base: .*nowhere.yaml: file not found"):
        sw.load_sweep(p)


def test_runs_grid_order_samples_and_ids(tmp_path):
    s = sw.load_sweep(write_sweep(tmp_path / "s.yaml", """\
        controllers: [pmpc, lqr]
        grid: {simulation.disturbance_scale: [0.5, 1.0], seed: [0, 1]}
        samples: {count: 3, seed: 7, keys: {learning.r: {loguniform: [0.01, 1.0]},
                                            controller.s: {choice: [8, 12]}}}
        """))
    assert s.keys == ("simulation.disturbance_scale", "seed", "learning.r", "controller.s")
    assert len(s.runs) == 2 * 2 * 3 * 2 and len({r.run_id for r in s.runs}) == len(s.runs)
    assert [r.values["simulation.disturbance_scale"] for r in s.runs[::12]] == [0.5, 1.0]  # first key slowest
    assert [r.controller for r in s.runs[:2]] == ["pmpc", "lqr"]
    drawn = [r.values["learning.r"] for r in s.runs[:6:2]]
    assert len(set(drawn)) == 3 and all(0.01 <= v <= 1.0 for v in drawn)
    again = sw.load_sweep(tmp_path / "s.yaml")
    assert [r.run_id for r in again.runs] == [r.run_id for r in s.runs]  # seeded samples, stable ids
    # the id is the hash of the resolved config (what runs/<id>/config.yaml holds), controller, plant
    r = s.runs[0]
    assert r.run_id == sw.run_id(r.config_yaml, r.controller, r.plant)
    assert "disturbance_scale: 0.5" in r.config_yaml and "seed: 0" in r.config_yaml
    other = sw.load_sweep(write_sweep(tmp_path / "t.yaml", "controllers: [lqr]\nsamples: {count: 3, seed: 8, "
                                                              "keys: {learning.r: {uniform: [0.01, 1.0]}}}\n"))
    assert {x.run_id for x in other.runs}.isdisjoint(x.run_id for x in s.runs)


def test_progress_line():
    p = sw.SweepProgress(total=10, skipped=2)
    assert p.eta_s is None and p.line() == "0/10 runs: 0 done, 0 failed, 0 running, ETA ?"
    p.done, p.failed, p.running, p.elapsed_s = 3, 1, 2, 40.0
    assert p.eta_s == pytest.approx(60.0) and p.line() == "4/10 runs: 3 done, 1 failed, 2 running, ETA 1:00"


# ----------------------------------------------------------------------------- on a Dask cluster


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """``dask scheduler`` and ``dask worker`` (two processes of one thread) on 127.0.0.1."""
    tmp = tmp_path_factory.mktemp("dask")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
    address = f"tcp://127.0.0.1:{_free_port()}"
    procs = [subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port",
                               address.rsplit(":", 1)[1], "--no-dashboard"], cwd=tmp, env=env,
                              stdout=subprocess.DEVNULL, stderr=open(tmp / "scheduler.log", "w"))]
    procs.append(subprocess.Popen([sys.executable, "-m", "dask", "worker", address, "--nworkers", "2",
                                   "--nthreads", "1", "--no-dashboard", "--local-directory", str(tmp)], cwd=tmp, env=env,
                                  stdout=subprocess.DEVNULL, stderr=open(tmp / "worker.log", "w")))
    try:
        client = Client(address, timeout=60)
        client.wait_for_workers(2, timeout=120)
        yield address, client
        client.shutdown()  # the scheduler and the workers close; faster than a signal to each
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()


def _starts(run_dir: Path) -> list[str]:
    f = run_dir / "attempts.log"
    return f.read_text().splitlines() if f.exists() else []


@pytest.fixture(scope="module")
def swept(cluster, tmp_path_factory):
    """The small sweep on the separate cluster, one worker process killed mid-run (SIGKILL)."""
    address, _ = cluster
    tmp = tmp_path_factory.mktemp("sweep")
    path = small_sweep(tmp / "small.yaml")
    spec = sw.load_sweep(path)
    out = tmp / "out"
    killed: dict = {}

    def kill_one() -> None:  # the worker of the first run to have flown trial 1, before it finishes
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:
            for r in spec.runs:
                d = out / "runs" / r.run_id
                starts = _starts(d)
                if starts and (d / "trial_1" / "flight.h5").exists() and not (d / sw.RESULT).exists():
                    pid = int(starts[0].split("pid=")[1].split()[0])
                    killed.update(run=r.run_id, pid=pid,
                                  kept={f: (d / "trial_1" / f).stat().st_mtime_ns
                                        for f in ("plan.h5", "flight.h5")})
                    os.kill(pid, signal.SIGKILL)
                    return
            time.sleep(0.02)

    watcher = threading.Thread(target=kill_one, daemon=True)
    watcher.start()
    states = []
    summary = sw.run_sweep(path, out, scheduler=address, progress=lambda st: states.append(sw.SweepProgress(
        **{k: getattr(st, k) for k in ("total", "done", "failed", "running", "skipped", "elapsed_s")})))
    watcher.join(5)
    return spec, out, summary, killed, states


def test_a_sweep_on_a_separately_started_cluster_with_a_worker_killed(swept):
    spec, out, summary, killed, states = swept
    assert summary["runs"] == 4 and summary["completed"] == 4 and summary["failed"] == 0 and summary["ran"] == 4
    assert killed, "no worker was killed mid-run"
    for r in spec.runs:
        d = out / "runs" / r.run_id
        res = json.loads((d / sw.RESULT).read_text())
        assert res["status"] == "completed" and [row["trial"] for row in res["rows"]] == [1, 2]
        for k in (1, 2):  # the usual artifacts of a trial loop (make trials, lmpc report)
            assert all((d / f"trial_{k}" / f).is_file() for f in ("plan.h5", "flight.h5", "learned.h5"))
        assert (d / "summary.json").is_file() and (d / "summary.md").is_file() and (d / "config.yaml").is_file()
        assert (d / "config.yaml").read_text() == r.config_yaml
        # one start for the finished runs, two for the killed one: resumed, its trial 1 kept
        assert len(_starts(d)) == (2 if r.run_id == killed["run"] else 1)
    d = out / "runs" / killed["run"]
    assert {f: (d / "trial_1" / f).stat().st_mtime_ns for f in ("plan.h5", "flight.h5")} == killed["kept"]
    # progress: running runs seen, counts only grow, the last state complete
    assert any(s.running > 0 for s in states) and states[-1].done == 4 and states[-1].running == 0
    assert all(a.done <= b.done for a, b in zip(states, states[1:]))


def test_the_table_has_a_row_per_run_and_trial(swept):
    spec, out, summary, _, _ = swept
    rows = sw.read_table(out / "results.csv")
    assert list(rows[0]) == sw.columns(spec)
    assert [(r["run_id"], r["trial"]) for r in rows] == [(x.run_id, str(k)) for x in spec.runs for k in (1, 2)]
    assert [r["simulation.disturbance_scale"] for r in rows] == ["0.5"] * 4 + ["1.0"] * 4
    assert {r["status"] for r in rows} == {"completed"}
    for r in rows:  # the numbers of each run's own report (lmpc report: the same code path)
        rep = json.loads((out / "runs" / r["run_id"] / "summary.json").read_text())["trials"][int(r["trial"]) - 1]
        for c in ("rms_xy_mm", "max_xy_mm", "solve_median_us", "solve_p99_us", "nonconverged"):
            assert float(r[c]) == rep[c]
    # learning helps with the larger disturbance
    by = {(r["controller"], r["simulation.disturbance_scale"], r["trial"]): float(r["rms_xy_mm"]) for r in rows}
    assert by[("pmpc", "1.0", "2")] < by[("pmpc", "1.0", "1")]
    with h5py.File(out / "results.h5") as f:
        g = f["results"]
        assert list(g.attrs["columns"]) == sw.columns(spec)
        np.testing.assert_array_equal(g["rms_xy_mm"][()], [float(r["rms_xy_mm"]) for r in rows])
        assert [x.decode() for x in g["run_id"][()]] == [r["run_id"] for r in rows]
        np.testing.assert_array_equal(g["trial"][()], [1, 2] * 4)
    md = (out / "summary.md").read_text()
    assert "4 runs: 4 completed, 0 aborted, 0 failed" in md and "| pmpc | 1.0 | 2 | 1/1 |" in md
    assert (out / "error_vs_simulation.disturbance_scale.png").stat().st_size > 1000


def test_a_run_is_the_same_without_dask(swept, tmp_path):
    """A run on a worker (the one resumed after its worker was killed) gives the numbers of the
    same run in a plain process without Dask, with BLAS on one thread as on the workers (the last
    bits depend on the thread count): the tables are equal apart from the timing columns."""
    spec, out, _, killed, _ = swept
    index = next(i for i, r in enumerate(spec.runs) if r.run_id == killed["run"])
    code = (f"import dataclasses\nfrom pathlib import Path\nfrom lmpc_cli import sweep as sw\ns = sw.load_sweep({str(spec.source)!r})\n"
            f"run = s.runs[{index}]\nres = sw.execute_run({str(tmp_path)!r}, run)\n"
            f"sub = dataclasses.replace(s, runs=(run,))\n"
            f"sw.write_table(sw.results_table(sub, {{run.run_id: res}}), Path({str(tmp_path)!r}), sub)\n")
    env = {**os.environ, **{v: "1" for v in sw.BLAS_THREADS}}
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, check=True, timeout=300)
    full = [r for r in sw.read_table(out / "results.csv") if r["run_id"] == killed["run"]]
    alone = sw.read_table(tmp_path / "results.csv")
    assert len(full) == len(alone) == 2 and alone[0]["status"] == "completed"
    for a, b in zip(full, alone):
        assert {c: v for c, v in a.items() if c not in sw.TIMING_COLUMNS} == \
            {c: v for c, v in b.items() if c not in sw.TIMING_COLUMNS}


def test_a_rerun_skips_finished_runs_and_resumes_the_others(swept, cluster):
    spec, out, _, _, _ = swept
    address, _ = cluster
    before = (out / "results.csv").read_text()
    starts = {r.run_id: len(_starts(out / "runs" / r.run_id)) for r in spec.runs}
    again = sw.run_sweep(spec, out, scheduler=address, plots=False)
    assert again["ran"] == 0 and again["skipped"] == 4 and again["completed"] == 4
    assert {r.run_id: len(_starts(out / "runs" / r.run_id)) for r in spec.runs} == starts
    assert (out / "results.csv").read_text() == before
    # a run stopped after trial 1 (no trial 2, no result): only it runs, from its trial 1
    lost = out / "runs" / spec.runs[2].run_id
    kept = (lost / "trial_1" / "flight.h5").stat().st_mtime_ns
    (lost / sw.RESULT).unlink()
    for f in (lost / "trial_2").iterdir():
        f.unlink()
    third = sw.run_sweep(spec, out, scheduler=address, plots=False)
    assert third["ran"] == 1 and third["skipped"] == 3 and third["completed"] == 4
    assert len(_starts(lost)) == starts[spec.runs[2].run_id] + 1
    assert (lost / "trial_1" / "flight.h5").stat().st_mtime_ns == kept
    (out.parent / "before.csv").write_text(before)
    assert sw.same_results(out / "results.csv", out.parent / "before.csv") == []


def test_a_failed_run_is_recorded_and_the_sweep_goes_on(swept, cluster):
    """A plan longer than generation.max_intervals fails at run time (the config accepts the
    value); the other run is the lqr run of the first sweep (the same config: skipped)."""
    _, out, _, _, _ = swept
    address, _ = cluster
    path = small_sweep(out.parent / "fail.yaml", grid="generation.max_intervals: [5, 24000]", controllers="[lqr]",
                       extra="  simulation.disturbance_scale: 0.5\n")
    spec = sw.load_sweep(path)
    summary = sw.run_sweep(spec, out, scheduler=address, plots=True)
    assert summary["failed"] == 1 and summary["completed"] == 1 and summary["ran"] == 1 and summary["skipped"] == 1
    failed = out / "runs" / spec.runs[0].run_id
    res = json.loads((failed / sw.RESULT).read_text())
    assert res["status"] == "failed" and res["error"].startswith("ConfigError: ") and "max_intervals" in res["error"]
    assert "Traceback" in (failed / "error.txt").read_text()
    rows = sw.read_table(out / "results.csv")
    assert [r["status"] for r in rows] == ["failed", "failed", "completed", "completed"]
    assert rows[0]["error"] == res["error"] and rows[0]["rms_xy_mm"] == ""
    md = (out / "summary.md").read_text()
    assert "## Runs not completed" in md and spec.runs[0].run_id in md
    # a failed run is not finished: a rerun tries it again (and it fails again, recorded again)
    assert sw.run_sweep(spec, out, scheduler=address, plots=False)["ran"] == 1


def test_killing_the_whole_sweep_and_rerunning_runs_only_the_unfinished(tmp_path, cluster):
    """``lmpc sweep`` on the default LocalCluster: killed (its process group, SIGKILL: the command,
    the cluster, the workers) after its first run finished; the rerun runs the others only."""
    path = small_sweep(tmp_path / "s.yaml", grid="seed: [0, 1, 2]", controllers="[lqr]")
    spec = sw.load_sweep(path)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "lmpc_cli", "sweep", str(path), "-o", str(out), "--workers", "1"],
                            cwd=ROOT, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            if any((out / "runs" / r.run_id / sw.RESULT).exists() for r in spec.runs):
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the sweep ended before it was killed"
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(30)
    done = {r.run_id: (out / "runs" / r.run_id / sw.RESULT).stat().st_mtime_ns for r in spec.runs
            if (out / "runs" / r.run_id / sw.RESULT).exists()}
    assert 1 <= len(done) < 3
    address, _ = cluster
    summary = sw.run_sweep(spec, out, scheduler=address, plots=False)
    assert summary["ran"] == 3 - len(done) and summary["skipped"] == len(done) and summary["completed"] == 3
    for rid, mtime in done.items():
        assert (out / "runs" / rid / sw.RESULT).stat().st_mtime_ns == mtime
        assert len(_starts(out / "runs" / rid)) == 1


def test_an_aborted_flight_ends_its_run_which_is_finished(swept, cluster):
    """A safety limit hit in trial 1 (a 0.001 rad tilt limit): the run is aborted, trial 2 not
    flown, the flight in flight.aborted.h5; an aborted run is a result, so a rerun skips it."""
    _, out, _, _, _ = swept
    address, _ = cluster
    spec = sw.load_sweep(small_sweep(out.parent / "abort.yaml", grid="safety.max_tilt: [0.001]",
                                     controllers="[lqr]"))
    summary = sw.run_sweep(spec, out, scheduler=address, plots=True)
    assert summary["aborted"] == 1 and summary["failed"] == 0
    d = out / "runs" / spec.runs[0].run_id
    assert (d / "trial_1" / "flight.aborted.h5").is_file() and not (d / "trial_1" / "flight.h5").exists()
    rows = sw.read_table(out / "results.csv")
    assert [r["status"] for r in rows] == ["aborted", "not flown"]
    assert "tilt" in rows[0]["error"] and rows[1]["error"] == "trial 1 aborted"
    assert "| aborted |" in (out / "summary.md").read_text()
    assert sw.run_sweep(spec, out, scheduler=address, plots=False)["ran"] == 0


def test_the_workers_are_checked_before_any_run(swept, cluster, tmp_path):
    _, out, _, _, _ = swept
    _, client = cluster
    facts = client.run(sw.worker_facts, str(out))
    assert len(facts) == 2 and all(f["sees_out"] and f["version"] == sw.__version__ and f["one_blas_thread"]
                                   for f in facts.values())

    class NoLmpc:  # a cluster whose workers lack the package: they cannot read the function
        def run(self, fn, *args):
            raise ModuleNotFoundError("No module named 'lmpc_cli'")

    with pytest.raises(ConfigError, match=r"^the Dask workers cannot run lmpc \(ModuleNotFoundError: No module "
                                          r"named 'lmpc_cli'\); install this lmpc-cli on every worker"):
        sw._check_workers(NoLmpc(), tmp_path, print)

    class Elsewhere:
        scheduler = type("S", (), {"address": "tcp://10.0.0.1:8786"})()

        def run(self, fn, *args):
            return {"tcp://10.0.0.2:1": {"version": "0.0", "sees_out": False, "host": "node2",
                                         "one_blas_thread": False}}

    said: list[str] = []
    sw._check_workers(Elsewhere(), tmp_path, said.append)
    assert said[0] == "dask: tcp://10.0.0.1:8786, 1 workers"
    assert "runs lmpc 0.0" in said[1] and "BLAS on several threads" in said[2]
    assert "node2" in said[3] and "shared by all workers" in said[3]


def test_an_unreachable_scheduler_or_too_few_workers_is_one_error(tmp_path, cluster):
    path = small_sweep(tmp_path / "s.yaml", grid="seed: [0]", controllers="[lqr]")
    address = f"tcp://127.0.0.1:{_free_port()}"  # nothing listens there
    with pytest.raises(ConfigError, match=f"^--scheduler: cannot connect to {address} ") as exc:
        sw.run_sweep(path, tmp_path / "out", scheduler=address, connect_timeout_s=1)
    assert "\n" not in str(exc.value)
    with pytest.raises(ConfigError, match=r"^--workers: tcp://127.0.0.1:\d+ has 2 of 3 workers after 1 s$"):
        sw.run_sweep(path, tmp_path / "out", scheduler=cluster[0], workers=3, wait_timeout_s=1)
    assert not list((tmp_path / "out" / "runs").iterdir())


# ----------------------------------------------------------------------------- the command line


def test_lmpc_sweep_bad_file_is_one_line_exit_2(tmp_path):
    from typer.testing import CliRunner

    from lmpc_cli.cli import app

    path = write_sweep(tmp_path / "bad.yaml", "grid: {simulation.disturbance_scale: [1.0, -1.0]}\n")
    r = CliRunner().invoke(app, ["sweep", str(path), "-o", str(tmp_path / "out")], catch_exceptions=False)
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert r.exit_code == 2 and len(lines) == 1 and lines[0].startswith(f"error: {path}: run ")
    assert "simulation.disturbance_scale: must be >= 0" in lines[0] and not (tmp_path / "out").exists()
    r = CliRunner().invoke(app, ["sweep", str(path), "-o", str(tmp_path / "out"), "--workers", "0"])
    assert r.exit_code == 2


def test_lmpc_sweep_on_the_cluster_and_its_exit_codes(swept, cluster):
    from typer.testing import CliRunner

    from lmpc_cli.cli import app

    _, out, _, _, _ = swept
    address, _ = cluster
    runner = CliRunner()
    ok = small_sweep(out.parent / "cli_ok.yaml", grid="safety.max_tilt: [0.001]", controllers="[lqr]")
    r = runner.invoke(app, ["sweep", str(ok), "-o", str(out), "--scheduler", address, "--workers", "2"],
                      catch_exceptions=False)
    assert r.exit_code == 0, r.output
    assert f"wrote {out / 'results.csv'}, results.h5, summary.md: 1 runs, 0 completed, 1 aborted, 0 failed" in r.output
    bad = small_sweep(out.parent / "cli_fail.yaml", grid="generation.max_intervals: [5]", controllers="[lqr]")
    r = runner.invoke(app, ["sweep", str(bad), "-o", str(out), "--scheduler", address, "-q", "--no-plots"],
                      catch_exceptions=False)
    assert r.exit_code == 1 and "error: 1 runs failed" in r.output
