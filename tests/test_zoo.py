"""The vehicle zoo through the public contract: `verify PROBLEM.py --scenario S --oracle
--json` on each vehicle of examples/ that the Falcon's tests do not cover, with the default
settings nobody tuned for it (and some with the gauss-newton-chord preset): the C against
the Python reference (replay and closed loop within the tolerance), tracked, inputs strictly
inside their bounds, and every judged MSE within 1.25x of the exact NMPC's over the first
seconds (docs/vehicles.md has whole runs from five starts each)."""

import json

import pytest

from conftest import EXAMPLES, cli

# vehicle -> (scenario, seconds): a hard start of each (a transient into the input bounds)
ZOO = {"cartpole": ("step-back", 3.0), "bicycle_car": ("launch", 3.0),
       "two_link_arm": ("reach", 3.0), "quadrotor": ("catch", 2.0)}
# the gauss-newton-chord preset too on a hard start docs/vehicles_chord.md finds it tracking
# (the two-link arm's reach from x0; it loses the cart-pole's step-back and the car's launch:
# a chord step in those transients is not enough)
CASES = [(v, "default") for v in ZOO] + [("two_link_arm", "gauss-newton-chord")]


@pytest.mark.slow
@pytest.mark.parametrize("vehicle,preset", CASES)
def test_zoo_vehicle_matches_python_and_tracks_like_the_oracle(vehicle, preset, build_root):
    scenario, seconds = ZOO[vehicle]
    chosen = [] if preset == "default" else ["--preset", preset]
    proc = cli("verify", EXAMPLES / f"{vehicle}.py", "--scenario", scenario, "--duration",
               seconds, "--oracle", "--json", *chosen, build_root=build_root)
    report = json.loads(proc.stdout)
    assert report["passed"], report["failures"]
    assert report["tracked"] and report["initialized"]
    assert report["max_rel_step_dev"] <= report["tolerance"]
    assert all(d > 0 for d in report["min_bound_distance"].values())
    for output, mse in report["mse"].items():
        assert mse <= 1.25 * report["oracle_mse"][output] + 1e-9, (output, mse,
                                                                   report["oracle_mse"])


def _reactor_setpoint(options, feed_unit: float):
    """The Python reference's closed loop of the reactor's set point over 0.1 h, the feed
    declared in `feed_unit` 1/h (the same OCP): (problem, run)."""
    from dataclasses import replace

    import cstr

    from codegen.check.closed_loop import RunSettings, simulate
    from codegen.derive import OcpFunctions
    from codegen.solvers import get
    problem = cstr.make_problem(feed_unit=feed_unit)
    ocp = OcpFunctions(problem)
    scenario = replace(problem.scenario("setpoint"), duration=0.1)
    controller = get("cgmres").controller(problem, options, ocp, scenario)
    return problem, simulate(problem, controller, RunSettings.from_scenario(problem, scenario),
                             ocp)


@pytest.mark.parametrize("hessian", ["gauss_newton", "blend"])
def test_step_curvature_does_not_depend_on_the_units_of_an_input(hessian):
    """The Gauss-Newton curvature and the blend (its share of the model's curvature decided
    by the inertia of the stage Hessian, which a change of units keeps) give a step invariant
    to a change of units of an input (the feed of the reactor in 1/h or in 0.01/h: the same
    closed loop), which is why they track the reactor whatever its units; the Gershgorin
    shift of the exact Hessian does not (its cross terms enter the diagonal in the units of
    the variables: docs/cgmres.md; the default's freeze guard keeps its closed loop within
    1 %, the next test)."""
    from dataclasses import replace

    import numpy as np

    from codegen.solvers.cgmres.options import PRESETS
    options = replace(PRESETS["gauss-newton"], hessian=hessian,
                      mu_band=1e3 if hessian == "blend" else 0.0)  # as blend_hessian.json
    feeds = []
    for unit in (1.0, 0.01):
        _, run = _reactor_setpoint(options, unit)
        feeds.append((np.asarray(run.u)[:, 0] * unit, np.asarray(run.x)))
    (u1, x1), (u2, x2) = feeds
    assert np.max(np.abs(u1 - u2)) <= 1e-8 * np.max(np.abs(u1))
    assert np.max(np.abs(x1 - x2)) <= 1e-9 * np.max(np.abs(x1))


def test_default_tracks_the_reactor_whatever_the_units_of_its_feed():
    """The default's freeze guard (a stage takes the cost's curvature where the Gershgorin
    shift would raise an input's more than tenfold) makes the reactor's closed loop nearly
    independent of the units its feed is declared in (1/h, 0.01/h, 100/h): the same C_b MSE
    to 1 %, at the level the set point allows (0.1 h: 6.4e-4; the default before the guard:
    4.3e-3, 4.4e-2 and 6.4e-4 in those units)."""
    from codegen.check.metrics import tracking_mse
    from codegen.solvers.cgmres.options import PRESETS
    mse = [tracking_mse(*_reactor_setpoint(PRESETS["gauss-newton"], unit))["C_b"]
           for unit in (1.0, 0.01, 100.0)]
    assert max(mse) <= 1.01 * min(mse), mse
    assert max(mse) < 1e-3, mse


@pytest.mark.slow
@pytest.mark.parametrize("settings", ["default", "tuned"])
def test_reactor_tracks_like_the_oracle(settings, build_root):
    """The reactor, whose feed the Gershgorin shift froze until the default's stages went
    Gauss-Newton where it would (docs/cgmres.md), with the default and with what `tune` chose
    for it (docs/tuned/cstr.json): C against Python, the set point under the plant mismatch
    tracked within 1.25x of the exact NMPC."""
    tuned = EXAMPLES.parent / "docs" / "tuned" / "cstr.json"
    chosen = ["--settings", tuned] if settings == "tuned" else []
    proc = cli("verify", EXAMPLES / "cstr.py", "--scenario", "setpoint-mismatch", "--duration",
               0.1, "--oracle", "--json", *chosen, build_root=build_root)
    report = json.loads(proc.stdout)
    assert report["passed"], report["failures"]
    assert report["tracked"] and report["max_rel_step_dev"] <= report["tolerance"]
    assert all(d > 0 for d in report["min_bound_distance"].values())
    assert report["mse"]["C_b"] <= 1.25 * report["oracle_mse"]["C_b"] + 1e-9, report


# the start p3 of vehicles.md's eight-fast (seed 0): the unicycle backwards at its reverse
# speed bound, where a full Newton step of the blend curvature jumps the speed across its range
EIGHT_FAST_P3 = "-0.4764263398682923,0.20790996426803499,3.0985504475297483"


@pytest.mark.parametrize("band", [0.0, 1e3])
def test_mu_band_keeps_the_multipliers_of_a_jump_across_an_input_range(band):
    """A step across an input's range leaves the multiplier's linearization far from the new
    distance to the bounds: without the band the multipliers of the blend step grow past
    1e100 within the first second and the update reports DIVERGED; with it every multiplier
    stays within mu_band of gamma / w at every sample and no update diverges."""
    from dataclasses import replace

    import numpy as np

    from codegen.check.closed_loop import RunSettings, simulate
    from codegen.derive import OcpFunctions
    from codegen.problem import load_problem
    from codegen.solvers import get
    from codegen.solvers.cgmres.options import PRESETS
    from codegen.status import DIVERGED
    problem = load_problem(EXAMPLES / "unicycle_cgmres.py")
    options = replace(PRESETS["gauss-newton"], hessian="blend", mu_band=band)
    ocp = OcpFunctions(problem)
    scenario = replace(problem.scenario("eight-fast"), duration=1.0)
    controller = get("cgmres").controller(problem, options, ocp, scenario)
    worst, update = [], controller.update

    def logged(t, x):
        out = update(t, x)
        w, _, _ = controller.bound_terms(controller.U)
        worst.append(np.max(np.abs(np.log(controller.mu * w / controller.gamma))))
        return out
    controller.update = logged
    x0 = np.array([float(v) for v in EIGHT_FAST_P3.split(",")])
    with np.errstate(all="ignore"):  # the run without the band overflows
        run = simulate(problem, controller, RunSettings.from_scenario(problem, scenario, x0=x0),
                       ocp)
    diverged = int(np.sum((np.asarray(run.status) & DIVERGED) != 0))
    if band:
        assert diverged == 0 and max(worst) <= np.log(band) * (1 + 1e-12), max(worst)
    else:  # the failure the band is for
        assert diverged > 0 and max(worst) > np.log(1e100), max(worst)


@pytest.mark.slow
def test_blend_tracks_the_jump_across_an_input_range_in_c_like_python(build_root):
    """The same start through the C with the blend's settings file (mu_band 1e3): C against
    Python in replay and closed loop, tracked, inputs inside their bounds, no DIVERGED
    sample."""
    blend = EXAMPLES / "settings" / "blend_hessian.json"
    proc = cli("verify", EXAMPLES / "unicycle_cgmres.py", "--scenario", "eight-fast",
               "--duration", 3.0, f"--x0={EIGHT_FAST_P3}", "--json", "--settings", blend,
               build_root=build_root)
    report = json.loads(proc.stdout)
    assert report["passed"], report["failures"]
    assert report["tracked"] and report["max_rel_step_dev"] <= report["tolerance"]
    assert all(d > 0 for d in report["min_bound_distance"].values())
