"""The bench command runs on a tiny configuration and produces well-formed output. (Timings
are never asserted: they belong to bench/ and docs/benchmarks.md.)"""

import json
import math

import pytest

from test_cli import cli
from conftest import FALCON, ROOT


def test_bench_tiny_configuration(build_root, tmp_path):
    md = tmp_path / "bench.md"
    proc = cli("bench", FALCON, "--horizons", "3,4", "--presets", "robust,dissertation",
               "--duration", "1", "--min-updates", "20", "--json", "-o", md,
               build_root=build_root)
    report = json.loads(proc.stdout)
    rows = report["results"]
    assert [(r["preset"], r["N"]) for r in rows] == [("robust", 3), ("robust", 4),
                                                    ("dissertation", 3), ("dissertation", 4)]
    for r in rows:
        assert r["updates"] >= 20
        for key in ("median_us", "p99_us", "instructions_per_update", "residual_us",
                    "instructions_per_residual", "floor_instructions", "workspace_bytes"):
            assert isinstance(r[key], (int, float)) and math.isfinite(r[key]) and r[key] > 0, key
        assert r["min_us"] <= r["median_us"] <= r["p99_us"]
        assert r["residual_evals_per_update"] == (11 if r["preset"] == "robust" else 7)
        # The floor is part of the update: the overhead cannot be negative.
        assert r["floor_instructions"] < r["instructions_per_update"]
    assert set(report["scaling"]) == {"cgmres/robust", "cgmres/dissertation"}
    assert report["profile"]["functions"]["falcon_cgmres_update"] > 0
    text = md.read_text()
    assert "## Per update" in text and "cgmres/robust" in text and "Scaling in N" in text
    assert "Machine:" in text and "nmpc-codegen bench" in text


def test_bench_rejects_bad_horizons(build_root):
    proc = cli("bench", FALCON, "--horizons", "5,x", build_root=build_root, check=False)
    assert proc.returncode == 2 and "--horizons" in proc.stderr


@pytest.mark.slow
def test_bench_distributed_controllers(build_root, tmp_path):
    proc = cli("bench", ROOT / "examples" / "falcon_dmpc.py", "--horizons", "3,4",
               "--controllers", "dmpc,bsc", "--duration", "1", "--min-updates", "20", "--json",
               build_root=build_root)
    report = json.loads(proc.stdout)
    assert [(r["solver"], r["N"]) for r in report["results"]] == [
        ("dmpc/dmpc", 3), ("dmpc/dmpc", 4), ("dmpc/bsc", 3), ("dmpc/bsc", 4)]
    for r in report["results"]:
        assert r["instructions_per_update"] > 0 and r["median_us"] > 0
        assert r["residual_evals_per_update"] is None and "floor_instructions" not in r
    assert set(report["scaling"]) == {"dmpc/dmpc", "dmpc/bsc"}
    bad = cli("bench", ROOT / "examples" / "falcon_dmpc.py", "--peers", build_root=build_root,
              check=False)
    assert bad.returncode != 0 and "report dmpc" in bad.stderr


def test_bench_times_the_split_feedback_alone(build_root):
    """The default preset's split row: the feedback's instructions (the latency path) are a
    small fixed number, the same at every N; the preparation costs the whole update."""
    proc = cli("bench", FALCON, "--horizons", "3,4", "--presets", "gauss-newton",
               "--duration", "1", "--min-updates", "20", "--json", build_root=build_root)
    rows = json.loads(proc.stdout)["results"]
    update = {r["N"]: r for r in rows if r["solver"] == "cgmres/gauss-newton"}
    split = {r["N"]: r for r in rows if r["solver"] == "cgmres/gauss-newton split: feedback"}
    assert set(update) == set(split) == {3, 4}
    fb = [split[N]["instructions_per_update"] for N in (3, 4)]
    assert abs(fb[0] - fb[1]) <= 0.01 * fb[0], fb  # NU * NX multiply-adds, whatever N
    for N in (3, 4):
        assert split[N]["instructions_per_update"] < 0.02 * update[N]["instructions_per_update"]
        assert split[N]["prepare_instructions"] >= update[N]["instructions_per_update"]
        assert split[N]["updates"] >= 20 and split[N]["median_us"] > 0
