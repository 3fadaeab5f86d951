"""WS-MOMPC path following (dissertation section 5.5.1, examples/falcon_mompc.py) and the
sample values it rests on: the weight alpha of (5.18) evaluated from the measured state at
every sample, in the generated C as in the Python reference and the oracle; the path reached
and the surge held as the exact WS-MOMPC (IPOPT) does; the larger beta, the sooner on the path
(Figure 5.1); the printed input cost holding a slower surge than Figure 5.2 (docs/mompc.md)."""

import numpy as np
import pytest

from codegen.check.binding import load_controller
from codegen.check.closed_loop import RunSettings
from codegen.check.harness import build_harness
from codegen.check.metrics import max_rel_dev
from codegen.check.verify import generated_for
from codegen.problem import load_problem
from codegen.status import BAD_ARGUMENT, DIVERGED, OK, RECOVERED
from codegen.studies.mompc_figures import _runs, figures

from conftest import ROOT

MOMPC = ROOT / "examples" / "falcon_mompc.py"


@pytest.fixture(scope="module")
def mompc():
    return load_problem(MOMPC)


def _params(problem, **values):
    names = [p.name for p in problem.parameter_specs]
    params = problem.default_parameters()
    for name, value in values.items():
        params[names.index(name)] = value
    return params


@pytest.mark.parametrize("scenario,beta,feedforward", [("sine", 10.0, 1.0),
                                                       ("sine-offset", 1.0, 1.0),
                                                       ("sine", 1.0, 0.0)])
def test_ws_mompc_in_c_follows_the_path_as_the_exact_solution(mompc, build_root, scenario,
                                                             beta, feedforward):
    gen = generated_for(mompc, scenario, None, build_root)
    c, py, ipopt, exact = _runs(gen, build_root, _params(mompc, beta=beta,
                                                         feedforward=feedforward), lambda: 0)
    assert max_rel_dev(c.x, py.x) <= 1e-8 and max_rel_dev(c.u, py.u) <= 1e-8
    fc, fe = figures(mompc, c), figures(mompc, ipopt)
    assert fc["reached"] <= 2.5 and abs(fc["reached"] - fe["reached"]) <= 0.2
    assert fc["path_rms"] <= 1.05 * fe["path_rms"]
    assert fc["path_late"] <= 0.03
    assert abs(fc["surge_mean"] - fe["surge_mean"]) <= 2e-3
    assert fc["margin"] > 0  # every applied input strictly inside its range
    assert not np.any(c.status & (DIVERGED | RECOVERED))
    if feedforward:  # Figure 5.2: the surge held at u_r = 1 m/s after the transient
        assert abs(fc["surge_mean"] - 1.0) <= 0.01 and fc["surge_dev"] <= 0.05
    else:  # the thrust penalized from zero: the exact optimum itself runs slower
        assert fe["surge_mean"] < 0.85


def test_a_larger_beta_reaches_the_path_sooner(mompc, build_root):
    """Figure 5.1: beta sets how fast alpha weighs Path Convergence over Speed Assignment."""
    gen = generated_for(mompc, "sine", None, build_root)
    h = build_harness(gen, build_root)
    settings = RunSettings.from_scenario(mompc, gen.scenario, duration=5.0)
    reached = []
    for beta in (0.1, 1.0, 10.0):
        work = build_root / "mompc-beta" / f"{beta:g}"
        work.mkdir(parents=True, exist_ok=True)
        run = h.closed_loop(settings, work, params=_params(mompc, beta=beta))
        reached.append(figures(mompc, run)["reached"])
    assert reached[0] >= reached[1] >= reached[2] and reached[2] < reached[0], reached


def test_a_sample_value_is_computed_not_set(mompc, build_root):
    """set_parameter refuses the sample value (C and Python), takes the others; a changed
    beta changes the input from the same state (the C evaluates alpha from it)."""
    gen = generated_for(mompc, "sine", None, build_root)
    ctl = load_controller(gen.path, build_dir=build_root / "binding")
    ref = gen.controller()
    names = [p.name for p in mompc.parameter_specs]
    alpha = names.index("alpha")
    assert int(ctl.set_parameter("alpha", 0.5)) & BAD_ARGUMENT
    assert ref.set_parameter(alpha, 0.5) == BAD_ARGUMENT
    x0 = np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    inputs = []
    for beta in (0.1, 10.0):
        assert int(ctl.set_parameter("beta", beta)) == OK
        assert ref.set_parameter(names.index("beta"), beta) == OK
        u_c, _ = ctl.init(0.0, x0)
        u_py, _ = ref.init(0.0, x0)
        np.testing.assert_allclose(u_c, u_py, rtol=1e-9, atol=1e-9)
        assert ref.params[alpha] == pytest.approx(mompc.hold(x0, ref.params)[alpha])
        inputs.append(np.asarray(u_c))
    assert np.max(np.abs(inputs[0] - inputs[1])) > 1.0  # a different alpha, another input


def test_exact_lo_mompc_holds_the_ordering_and_assigns_the_speed():
    """Algorithm 4 by IPOPT (examples/falcon_lo_mompc.py): at every sample objective 1 of the
    applied sequence is within epsilon of its optimum, the path is reached, and objective 2
    brings the surge to u_r, which objective 1 alone leaves at rest."""
    from codegen.check.closed_loop import simulate
    from codegen.problem.loader import load_module
    from codegen.studies.lo_mompc import LexicographicController, ordering
    m = load_module(ROOT / "examples" / "falcon_lo_mompc.py")
    settings = RunSettings.from_scenario(m.primary, m.primary.scenario("sine"), duration=6.0)
    ctl = LexicographicController(m.primary, m.secondary)
    run = simulate(m.primary, ctl, settings)
    check = ordering(ctl.log)
    assert check["held"] == check["samples"] == run.t.size and check["failures"] == 0
    assert check["J2_gain_median"] > 0.5
    f = figures(m.primary, run)
    assert f["reached"] <= 1.5 and f["path_late"] <= 0.05
    late = run.t >= 4.0
    assert abs(np.mean(run.x[late, m.primary.state_names.index("u")]) - 1.0) <= 0.05
    assert np.min(run.x[:, m.primary.state_names.index("sdot")]) >= -1e-8  # Forward Motion


def test_output_errors_in_the_harness_batch_as_in_python(mompc, build_root, tmp_path):
    """The output errors (path error at the vehicle's own s, surge error) that the campaign
    and tune columns take from the C harness equal the Python figures of the same run."""
    from codegen.campaign.spec import Loop
    from codegen.campaign.worker import read_trajectory, run_loops
    from codegen.check.metrics import tracking_mse
    gen = generated_for(mompc, "sine", None, build_root)
    settings = RunSettings.from_scenario(mompc, gen.scenario, duration=5.0)
    result = run_loops(build_harness(gen, build_root),
                       {"duration": 5.0, "timeout": 600.0,
                        "loops": [vars(Loop.of_settings(0, settings))]}, tmp_path)
    row = result["rows"][0]
    mse = tracking_mse(mompc, read_trajectory(mompc, tmp_path / "0.csv"))
    assert set(mse) == {"path X", "path Y", "surge"} and mse["path X"] > 1e-4
    for label, value in mse.items():
        assert row[f"mse.{label}"] == pytest.approx(value, rel=1e-9, abs=1e-15), label
