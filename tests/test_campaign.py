"""`nmpc-codegen campaign`: deterministic expansion, the same Parquet whatever the number of
workers, resume, failures recorded and never fatal, the C batch mode against the Python
closed loop, replay of one row, and the cluster path (separately started dask scheduler and
worker processes)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pyarrow.parquet as pq
import pytest

from codegen.campaign import load_spec, plan, run_campaign
from codegen.campaign.noise import offsets
from codegen.campaign.worker import run_task
from codegen.problem import load_problem

from conftest import EXAMPLES, FALCON, cli

SMALL = """
[campaign]
loops = 6
seed = 3
batch = 4
duration = 8.0

[grid]
scenario = ["circle"]

[plant]
"*" = {uniform = [0.8, 1.2]}
Mu = {grid = [0.9, 1.1]}

[start]
"*" = {uniform = [-0.5, 0.5]}

[noise]
X = 0.01
Y = 0.01
psi = {uniform = [0.0, 0.01]}

[faults]
dropout = 0.02
"""


@pytest.fixture()
def small(tmp_path):
    path = tmp_path / "small.toml"
    path.write_text(SMALL)
    return path


def _spec(tmp_path, text, name="spec.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.fast
def test_expansion_is_deterministic_and_seeded(small, tmp_path):
    a, b = plan(FALCON, small), plan(FALCON, small)
    assert [t.key for t in a.tasks] == [t.key for t in b.tasks]
    assert [len(t.loops) for t in a.tasks] == [4, 2, 4, 2]  # two grid points (Mu) of 6 loops
    loops = [lp for t in a.tasks for lp in t.loops]
    assert [lp.loop for lp in loops] == list(range(12))
    assert {lp.axes["plant.Mu"] for lp in loops} == {0.9, 1.1}
    assert len({lp.axes["plant.Xu"] for lp in loops}) == 12  # drawn per loop
    assert all(lp.noise[:2] == [0.01, 0.01] and 0 <= lp.noise[2] <= 0.01 for lp in loops)
    assert any(lp.events for lp in loops) and all(ev[2] == 0 for lp in loops for ev in lp.events)
    other = _spec(tmp_path, SMALL.replace("seed = 3", "seed = 4"), "other.toml")
    c = plan(FALCON, other)
    assert not {t.key for t in c.tasks} & {t.key for t in a.tasks}


@pytest.mark.fast
@pytest.mark.parametrize("text, message", [
    ("[campain]\nloops = 2\n", "unknown section [campain]"),
    ("[campaign]\nloops = 0\n", "[campaign] loops: expected an integer >= 1"),
    ("[plant]\nmass = 1.1\n", "[plant] mass: not a name of the problem"),
    ("[plant]\nMu = {uniform = [1.3, 0.7]}\n", "lower above upper"),
    ("[plant]\nMu = {triangular = [1, 2]}\n", "give one of value, uniform"),
    ("[noise]\nX = -0.1\n", "[noise] X: a noise std must be a non-negative number"),
    ("[faults]\ndropout = 1.5\n", "[faults] dropout: a probability in [0, 1]"),
    ("[grid]\nscenario = [\"square\"]\n", "square"),
    ("[grid]\nprecision = [\"half\"]\n", "use \"double\" or \"float\""),
    ("[start]\nunits = \"metres\"\n", "[start] units"),
    ("loops = [\n", "not valid TOML"),
    ("[grid]\npreset = [\"fastest\"]\n", "unknown preset 'fastest'"),
    ("[campaign]\nmetrics = [\"mse.Z\"]\n", "'mse.Z' is not a metric"),
    ("[grid]\noptions = [{krylov = 3}]\n", "krylov"),
])
def test_malformed_specs_are_refused_by_name(falcon, tmp_path, text, message):
    with pytest.raises(Exception) as info:
        load_spec(_spec(tmp_path, text), falcon)
    assert message in str(info.value)


def test_same_results_whatever_the_workers_and_resumes(small, tmp_path, build_root):
    one = run_campaign(FALCON, small, tmp_path / "one", workers=1, root=build_root)
    two = run_campaign(FALCON, small, tmp_path / "two", workers=2, root=build_root)
    a = pq.read_table(tmp_path / "one" / "results.parquet")
    b = pq.read_table(tmp_path / "two" / "results.parquet")
    assert a.num_rows == 12 and a.column("loop").to_pylist() == list(range(12))
    assert a.equals(b)  # bit for bit
    assert one["failed"] == two["failed"] == 0
    assert one["tracked"] == 12 and one["inputs_inside"] == 12
    # Resume: a campaign stopped before its last task runs only that task again.
    p = plan(FALCON, small)
    (tmp_path / "two" / "tasks" / f"{p.tasks[-1].key}.parquet").unlink()
    again = run_campaign(FALCON, small, tmp_path / "two", workers=1, root=build_root)
    assert again["tasks_run"] == 1
    assert pq.read_table(tmp_path / "two" / "results.parquet").equals(a)
    done = run_campaign(FALCON, small, tmp_path / "two", workers=1, root=build_root)
    assert done["tasks_run"] == 0


def test_c_batch_loop_matches_the_python_closed_loop(small, build_root):
    """A noisy loop with a sensor dropout: the harness's batch mode (its noise generator,
    events and metrics in C) against the Python reference controller in the Python closed
    loop with the same offsets (codegen.campaign.noise)."""
    from codegen.check.closed_loop import RunSettings, simulate
    from codegen.check.metrics import tracking_mse
    from codegen.check.verify import generated_for
    p = plan(FALCON, small)
    task = p.tasks[0]
    lp = next(lp for lp in task.loops if lp.events)
    row = run_task(p.bundle, {**task.payload(), "loops": [vars(lp)]}, build_root)["rows"][0]
    pr = load_problem(FALCON)
    gen = generated_for(pr.replace(N=task.build["N"]), task.build["scenario"], None, build_root)
    steps = int(round(task.duration / pr.sample_time))
    settings = RunSettings(task.build["scenario"], task.duration, np.array(lp.x0),
                           np.array(lp.plant), np.array(lp.disturbance))
    settings.measurement_offsets = offsets(lp.noise, lp.seed, lp.events, steps)
    assert np.isnan(settings.measurement_offsets).any() and \
        np.nanmax(np.abs(settings.measurement_offsets)) > 0
    traj = simulate(gen.problem, gen.controller(), settings, gen.ocp)
    mse = tracking_mse(gen.problem, traj)
    for label, value in mse.items():
        assert row[f"mse.{label}"] == pytest.approx(value, rel=1e-8, abs=1e-14), label
    assert row["status.nonfinite_input"] == int(np.sum((traj.status & 1) != 0)) > 0
    assert row["max_residual"] == pytest.approx(float(np.max(traj.residual)), rel=1e-6)


def test_failures_are_recorded_with_a_reproducer_and_never_stop_the_campaign(tmp_path,
                                                                            build_root):
    # A task that times out, and a plant that cannot be integrated (no surge mass): both are
    # rows marked failed, the campaign finishes, exits 0 and says how to replay each.
    spec = _spec(tmp_path, """
[campaign]
loops = 4
batch = 2
timeout = 0.001
duration = 30.0
[grid]
scenario = ["circle"]
""")
    proc = cli("campaign", FALCON, spec, "-o", tmp_path / "out", build_root=build_root)
    rows = pq.read_table(tmp_path / "out" / "results.parquet").to_pylist()
    assert len(rows) == 4 and all(r["failed"] and "timeout" in r["error"] for r in rows)
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert "Failed loops" in summary and "--replay 3" in summary
    assert "failed 4" in proc.stdout
    broken = _spec(tmp_path, "[campaign]\nloops = 2\nduration = 5.0\n[plant]\nMu = 0.0\n",
                   "broken.toml")
    p = plan(FALCON, broken)
    result = run_task(p.bundle, p.tasks[0].payload(), build_root)
    assert [r["failed"] for r in result["rows"]] == [True, True]
    assert "non-finite" in result["rows"][0]["error"]


def test_smoke_campaign_and_replay_of_a_row(tmp_path, build_root):
    """The contract: 200 Falcon closed loops over plant parameters and starts, one row each;
    quiet when stderr is not a terminal; any row replays alone to the same values."""
    smoke = EXAMPLES / "campaigns" / "smoke.toml"
    out = tmp_path / "smoke"
    proc = cli("campaign", FALCON, smoke, "-o", out, "--workers", "2", build_root=build_root)
    assert "campaign:" not in proc.stderr
    table = pq.read_table(out / "results.parquet")
    rows = table.to_pylist()
    assert table.num_rows == 200 and [r["loop"] for r in rows] == list(range(200))
    assert {"plant.Mu", "start.X", "mse.X", "mse.Y", "status.diverged"} <= set(table.column_names)
    assert all(r["tracked"] and r["inputs_inside"] and not r["failed"] for r in rows)
    assert (out / "img" / "mse_histograms.png").is_file()
    worst = max(rows, key=lambda r: r["mse.X"])
    again = cli("campaign", FALCON, smoke, "-o", out, "--replay", worst["loop"],
                build_root=build_root)
    assert "identical to the campaign's row: yes" in again.stdout
    assert (out / "replay" / f"{worst['loop']}.png").is_file()


def test_cluster_path_with_a_separately_started_scheduler_and_worker(small, tmp_path,
                                                                     build_root):
    dask = [sys.executable, "-m", "dask"]
    address_file = tmp_path / "scheduler.json"
    env = {**os.environ, "NMPC_CODEGEN_BUILD_DIR": str(build_root)}
    procs = [subprocess.Popen(dask + ["scheduler", "--scheduler-file", str(address_file),
                                      "--port", "0", "--no-dashboard"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path)]
    try:
        deadline = time.time() + 60
        while not address_file.exists() and time.time() < deadline:
            time.sleep(0.2)
        assert address_file.exists(), "dask scheduler did not start"
        time.sleep(0.5)
        address = json.loads(address_file.read_text())["address"]
        procs.append(subprocess.Popen(
            dask + ["worker", address, "--nworkers", "1", "--nthreads", "1", "--no-dashboard"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path, env=env))
        proc = cli("campaign", FALCON, small, "-o", tmp_path / "cluster", "--scheduler",
                   address, build_root=build_root)
        assert "12 closed loops" in proc.stdout
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            p.wait(timeout=30)
    workers = {json.loads(f.read_text())["worker"]
               for f in (tmp_path / "cluster" / "tasks").glob("*.json")}
    assert len(workers) == 1 and str(os.getpid()) not in next(iter(workers))
    local = run_campaign(FALCON, small, tmp_path / "local", workers=1, root=build_root)
    assert local["failed"] == 0
    assert pq.read_table(tmp_path / "cluster" / "results.parquet").equals(
        pq.read_table(tmp_path / "local" / "results.parquet"))


@pytest.mark.fast
def test_workers_and_scheduler_are_exclusive(small, tmp_path):
    proc = cli("campaign", FALCON, small, "-o", tmp_path / "x", "--workers", "2",
               "--scheduler", "tcp://127.0.0.1:1", check=False)
    assert proc.returncode == 2 and "--workers" in proc.stderr


@pytest.mark.fast
def test_progress_line_on_a_terminal_only(capsys):
    from codegen.campaign.run import _Progress
    quiet = _Progress(100, 0)
    quiet.tty = False
    quiet(50, 2)
    assert capsys.readouterr().err == ""
    shown = _Progress(100, 0)
    shown.tty = True
    shown(50, 2)
    shown(50, 2)
    err = capsys.readouterr().err
    assert "1/2 tasks, 50/100 loops" in err and "loops/s, ETA" in err and err.endswith("\n")
