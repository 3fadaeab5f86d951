"""`nmpc-codegen tune`: the cheapest candidate that tracks every case, repeatable, written where
`build --settings` (and Problem.use_settings) take it, visible in metadata.json."""

from __future__ import annotations

import json

import pytest

from codegen.build import generate, prepare
from codegen.studies.tune import tune, tune_table, write_settings
from codegen.studies.vehicles import perturbed_starts

from conftest import EXAMPLES, cli, require_tool

UNICYCLE = EXAMPLES / "unicycle_cgmres.py"
CANDIDATES = [("dissertation", {}), ("gauss-newton", {}), ("gauss-newton", {"gn_iterations": 1})]


@pytest.fixture(scope="module")
def unicycle():
    from codegen.problem import load_problem
    return load_problem(UNICYCLE)


@pytest.mark.fast
def test_perturbed_starts_are_seeded_and_scaled(unicycle):
    a = perturbed_starts(unicycle, "eight", 3, seed=7)
    b = perturbed_starts(unicycle, "eight", 3, seed=7)
    c = perturbed_starts(unicycle, "eight", 3, seed=8)
    assert all((x == y).all() for x, y in zip(a, b))
    assert not all((x == y).all() for x, y in zip(a, c))
    x0 = unicycle.scenario("eight").x0
    for x in a:
        assert all(abs(x[i] - x0[i]) <= s for i, s in enumerate(unicycle.state_scales))


@pytest.mark.fast
def test_blend_candidates_carry_the_multiplier_band_of_its_settings_file(unicycle):
    """The blend is searched, and used from its settings file, only with the multiplier band
    its steps need (docs/cgmres.md): the same value in both, each candidate builds."""
    from codegen.solvers import get
    from codegen.solvers.cgmres.options import BLEND_MU_BAND
    settings = json.loads((EXAMPLES / "settings" / "blend_hessian.json").read_text())
    assert settings["options"] == {"hessian": "blend", "mu_band": BLEND_MU_BAND}
    family = get("cgmres")
    blends = [o for _, o in family.tune_candidates(unicycle) if o.get("hessian") == "blend"]
    assert len(blends) == 16 and all(o["mu_band"] == BLEND_MU_BAND for o in blends)
    for o in blends:
        family.options_for(unicycle, "gauss-newton", **o)


@pytest.mark.slow
def test_tune_picks_the_cheapest_candidate_that_tracks_every_case(unicycle, build_root,
                                                                   tmp_path):
    require_tool("valgrind")
    record = tune(unicycle, build_root, scenarios=["eight"], perturbations=1,
                  candidates=CANDIDATES)
    again = tune(unicycle, build_root, scenarios=["eight"], perturbations=1,
                 candidates=CANDIDATES)
    assert record == again  # repeatable
    rows = record["candidates"]
    assert [r["cost"] for r in rows] == sorted(r["cost"] for r in rows)
    chosen = next(r for r in rows if r["preset"] == record["preset"]
                  and r["options"] == record["options"])
    assert chosen["evaluated"] and not chosen["failed"] and chosen["passed"] == 2
    cheaper = rows[:rows.index(chosen)]
    assert all(r["evaluated"] and r["failed"] for r in cheaper)  # each failed a case
    assert all(not r["evaluated"] for r in rows[rows.index(chosen) + 1:])
    assert record["all_cases_tracked"]
    text = tune_table(record)
    assert "tracks every case" in text and f"**{record['preset']}" in text

    path = tmp_path / "unicycle.settings.json"
    write_settings(record, path)
    gen_dir = tmp_path / "built"
    cli("build", UNICYCLE, "--settings", path, "-o", gen_dir, build_root=build_root)
    meta = json.loads((gen_dir / "metadata.json").read_text())
    assert meta["settings"]["settings_from"] == str(path)
    assert meta["settings"]["preset"] == record["preset"]
    for key, value in record["options"].items():
        assert meta["settings"]["options"][key] == value


@pytest.mark.fast
def test_a_problem_file_can_carry_its_settings(unicycle, tmp_path):
    pr = unicycle.replace()
    pr.use_settings({"solver": "cgmres", "preset": "gauss-newton",
                     "options": {"gn_iterations": 3}})
    _, preset, opts, _ = prepare(pr)
    assert (preset, opts.gn_iterations) == ("gauss-newton", 3)
    _, preset, opts, _ = prepare(pr, preset="gauss-newton")  # a named preset is that preset
    assert opts.gn_iterations == 2
    _, preset, _, _ = prepare(pr, preset="robust")
    assert preset == "robust"
    gen = generate(pr, tmp_path / "g")
    meta = json.loads((gen.path / "metadata.json").read_text())
    assert meta["settings"]["settings_from"] == "problem file"
    assert json.loads((generate(unicycle, tmp_path / "h").path / "metadata.json")
                      .read_text())["settings"]["settings_from"] is None


@pytest.mark.fast
def test_tune_cli_refuses_what_it_cannot_write(tmp_path):
    proc = cli("tune", UNICYCLE, "-o", tmp_path / "x.txt", check=False)
    assert proc.returncode == 2 and "-o/--output" in proc.stderr and ".json" in proc.stderr
