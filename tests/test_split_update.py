"""The split update (solver option split_update): prepare, the update at the state predicted
from the previous sample, before the measurement; feedback, the prepared input corrected by
the first-stage gain of the last Riccati sweep, after it. C against Python in closed loop,
tracking against the exact NMPC on a vehicle it was not tuned on and under a plant that is
not the model, the gain against the update's own sensitivity, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from codegen.build import generate
from codegen.check.harness import build_harness
from codegen.check.verify import generated_for, verify
from codegen.errors import ProblemError
from codegen.solvers import get as solver_family
from codegen.status import (BAD_ARGUMENT, CLIPPED, DIVERGED, NONFINITE_INPUT, NOT_INITIALIZED,
                            RECOVERED)

from conftest import EXAMPLES, compilers
from test_problem_matrix import _compile
from test_reliability import SANITIZE


def _load(name):
    from codegen.problem import load_problem
    return load_problem(EXAMPLES / f"{name}.py")


@pytest.mark.parametrize("example,scenario,overrides", [
    ("falcon_cgmres", "eight", {}),
    # the plant 30 % heavier than the model and a current: the prediction misses, the gain
    # corrects
    ("falcon_cgmres", "sine", {"plant": {"Mu": 1.3 * 283.6, "Mv": 1.3 * 593.2},
                               "disturbance": {"w_u": 20.0, "w_v": 20.0}}),
    ("cartpole", "sine-release", {}),
    # the reference supplied at run time: set for t_k before prepare
    ("unicycle_cgmres", "eight", {"runtime": True}),
])
def test_split_update_matches_python_and_tracks_like_the_exact_nmpc(build_root, example,
                                                                    scenario, overrides):
    problem = _load(example)
    if overrides.get("runtime"):
        problem = problem.replace(reference_mode="runtime")
    report = verify(problem, scenario, root=build_root, split=True, oracle="barrier",
                    plant_overrides=overrides.get("plant"),
                    disturbance=overrides.get("disturbance"))
    assert report["passed"], report["failures"]
    assert report["closed_loop_checked"]
    assert max(report["max_rel_state_dev"], report["max_rel_input_dev"]) <= 1e-8
    assert report["max_rel_step_dev"] is None  # the replay is of the update alone
    for k, mse in report["mse"].items():
        assert mse <= 1.25 * report["oracle_mse"][k] + 1e-9, (k, mse, report["oracle_mse"][k])
    c = report["_runs"]["C"]
    assert not np.any(c.status & (DIVERGED | RECOVERED))
    lo = np.array([i.lower for i in _load(example).input_specs])
    hi = np.array([i.upper for i in _load(example).input_specs])
    assert np.all((c.u > lo) & (c.u < hi)) and np.all(np.isfinite(c.u))


@pytest.mark.fast
def test_feedback_gain_is_the_updates_sensitivity_to_the_state(falcon):
    """feedback(x_hat + d) - feedback(x_hat) against update(x_hat + d) - update(x_hat) from
    the same solver state: the same to first order up to the LQ model's error (the gain is
    the convexified model's, the update takes two Newton steps), and feedback(x_hat) is the
    prepared input itself."""
    from codegen.derive import OcpFunctions
    family = solver_family("cgmres")
    options = family.options_for(falcon, split_update=True)
    ocp = OcpFunctions(falcon)
    t = 0.3

    def into_the_loop():  # five samples with the nominal model as the plant (deterministic)
        ctl = family.controller(falcon, options, ocp, falcon.scenario("circle"))
        x = np.array([0.1, -0.05, 0.2, 0.0, 0.0, 0.0])
        u, _ = ctl.init(0.0, x)
        for k in range(1, 6):
            ctl.prepare(0.05 * k, x, u)
            u, _ = ctl.feedback(ctl._x_hat)
            x = ctl._x_hat
        return ctl, x, u

    ctl, x, u = into_the_loop()
    status = ctl.prepare(t, x, u)
    assert status & ~CLIPPED == 0
    x_hat = ctl._x_hat.copy()
    u_hat, _ = ctl.feedback(x_hat)
    assert np.array_equal(u_hat, ctl._u_prep)
    d = np.array([0.01, -0.01, 0.005, 0.004, -0.002, 0.001])
    fb = ctl.feedback(x_hat + d)[0] - u_hat
    a, b = into_the_loop()[0], into_the_loop()[0]
    upd = a.update(t, x_hat + d)[0] - b.update(t, x_hat)[0]
    assert np.array_equal(b.U[:3], u_hat)  # the preparation is the update at x_hat
    assert np.linalg.norm(fb) > 1.0  # the gain does act
    # the same direction; the size is the convexified LQ model's (measured: 0.81 of the
    # update's response on the sway force, the same at d / 10 and d / 100: no curvature)
    cosine = np.dot(fb, upd) / (np.linalg.norm(fb) * np.linalg.norm(upd))
    assert cosine >= 0.99 and 0.75 <= np.linalg.norm(fb) / np.linalg.norm(upd) <= 1.25, \
        (fb, upd)


@pytest.mark.fast
def test_feedback_refuses_what_it_cannot_use(falcon):
    from codegen.derive import OcpFunctions
    family = solver_family("cgmres")
    ctl = family.controller(falcon, family.options_for(falcon, split_update=True),
                            OcpFunctions(falcon), falcon.scenario("circle"))
    x0 = np.zeros(6)
    assert ctl.feedback(x0)[1] == NOT_INITIALIZED
    u, _ = ctl.init(0.0, x0)
    u_fb, status = ctl.feedback(x0)  # no preparation since init
    assert status == BAD_ARGUMENT and np.array_equal(u_fb, u)
    assert ctl.prepare(0.05, np.full(6, math.nan), u) == NONFINITE_INPUT
    u_fb, status = ctl.feedback(x0)
    assert status == NONFINITE_INPUT and np.array_equal(u_fb, u)  # the plan's first input
    ctl.prepare(0.05, x0, u)
    u_fb, status = ctl.feedback(np.full(6, math.inf))
    assert status & NONFINITE_INPUT and np.array_equal(u_fb, ctl._u_prep)
    # a measurement far from the prediction: the correction stays inside the bounds
    u_fb, status = ctl.feedback(np.array([50.0, -50.0, 3.0, 5.0, -5.0, 2.0]))
    assert status & CLIPPED
    assert np.all(np.abs(u_fb) < 500.0) and np.all(np.isfinite(u_fb))
    with pytest.raises(ProblemError, match="split_update: only for step = gauss_newton"):
        family.options_for(falcon, "robust", split_update=True)


def test_split_update_compiles_warning_free_and_survives_the_random_driver(falcon, build_root,
                                                                          tmp_path):
    """The generated folder with the split update under gcc and clang -Werror (double and
    float), and the seeded random driver (prepare and feedback with any state, time, NULL
    pointers, before and after init) under the sanitizers: every input finite and strictly
    inside its bounds."""
    gen = generate(falcon, tmp_path / "gen", split_update=True)
    header = (gen.path / f"{falcon.name}.h").read_text()
    assert f"{falcon.name}_feedback" in header and f"{falcon.name}_prepare" in header
    for cc in compilers():
        _compile(gen.path, cc)
    _compile(gen.path, compilers()[0], [f"-D{falcon.name.upper()}_SINGLE_PRECISION"])
    cached = generated_for(falcon, None, None, build_root, split_update=True)
    h = build_harness(cached, build_root, c_flags=SANITIZE,
                      ld_flags="-fsanitize=address,undefined")
    for seed in (3, 4):
        counts = h.fuzz(seed, 1500, tmp_path)
        assert counts["violations"] == 0 and counts["updates"] > 1000


def test_split_update_through_the_python_binding_and_the_sample_counter(falcon, build_root):
    """The generated library's prepare/feedback called from Python (codegen.check.binding)
    agree with the reference; prepare_tick after init_tick gives the same inputs as prepare
    with the times those ticks stand for; a tick workspace refuses prepare, and a tick not
    after the previous one is BAD_TIME."""
    from codegen.check.binding import Status, load_controller
    from codegen.derive import OcpFunctions
    gen = generated_for(falcon, "circle", None, build_root, split_update=True)
    family = solver_family("cgmres")
    py = family.controller(falcon, family.options_for(falcon, split_update=True),
                           OcpFunctions(falcon), falcon.scenario("circle"))
    real, ticks = (load_controller(gen.path, build_dir=build_root) for _ in range(2))
    dt = falcon.sample_time
    x = np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
    u_py, _ = py.init(0.0, x)
    u_c, _ = real.init(0.0, x)
    u_t, _ = ticks.init_tick(7, x)
    assert np.array_equal(u_c, u_t) and np.allclose(u_c, u_py, rtol=1e-10, atol=1e-10)
    for k in range(1, 6):
        assert py.prepare(k * dt, x, u_py) & ~CLIPPED == 0
        assert real.prepare(k * dt, x, u_c) & ~Status.CLIPPED == Status(0)
        assert ticks.prepare_tick(7 + k, x, u_t) & ~Status.CLIPPED == Status(0)
        x = py._x_hat + np.array([0.01, -0.01, 0.002, 0.003, 0.0, 0.001])  # a measurement off
        u_py, _ = py.feedback(x)  # the prediction
        u_c, _ = real.feedback(x)
        u_t, _ = ticks.feedback(x)
        assert np.allclose(u_c, u_py, rtol=1e-10, atol=1e-10), (k, u_c, u_py)
        assert np.allclose(u_t, u_c, rtol=1e-12, atol=1e-12), (k, u_t, u_c)
    assert ticks.prepare_tick(12, x, u_t) & Status.BAD_TIME  # not after tick 12
    assert ticks.prepare(10.0, x, u_t) & Status.BAD_ARGUMENT  # the workspace counts ticks
    assert ticks.feedback(x)[1] & Status.BAD_ARGUMENT
    assert real.prepare_tick(9, x, u_c) & Status.BAD_ARGUMENT  # and this one times
