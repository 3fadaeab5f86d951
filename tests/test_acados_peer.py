"""acados SQP-RTI as a benchmark peer: the tapes that carry the OCP into acados' casadi
replay to the same functions, its closed loop on the same OCP tracks like the exact NMPC,
and what it cannot take is refused by name."""

import numpy as np
import pytest

from codegen.check.closed_loop import RunSettings, simulate
from codegen.check.metrics import tracking_mse
from codegen.check.oracle import controller_for
from codegen.check.verify import generated_for
from codegen.derive import OcpFunctions
from codegen.errors import BuildError
from codegen.problem import load_problem
from codegen.studies import acados_peer
from codegen.studies.acados_build import replay

from conftest import EXAMPLES


@pytest.mark.fast
@pytest.mark.parametrize("example", ["falcon_cgmres", "cartpole", "quadrotor", "two_link_arm"])
def test_tapes_replay_to_the_same_functions(example):
    import casadi as ca
    pr = load_problem(EXAMPLES / f"{example}.py")
    ex = acados_peer.Export(pr, OcpFunctions(pr))
    rng = np.random.default_rng(3)
    for f in (ex.disc, ex.cost, ex.cost_e):
        syms = [ca.SX.sym(f"a{i}", f.nnz_in(i)) for i in range(f.n_in())]
        rebuilt = ca.Function("rebuilt", syms, replay(acados_peer.tape(f), syms))
        for _ in range(3):
            args = [rng.normal(size=f.nnz_in(i)) for i in range(f.n_in())]
            for a, b in zip(f(*args) if f.n_out() > 1 else [f(*args)],
                            rebuilt(*args) if f.n_out() > 1 else [rebuilt(*args)]):
                np.testing.assert_allclose(np.array(b), np.array(a), rtol=1e-14, atol=0)


@pytest.mark.fast
def test_least_squares_form_reproduces_the_cost(falcon):
    """1/2 |z - yref|^2_W differs from the exported cost by a constant in z."""
    import casadi as ca
    ex = acados_peer.Export(falcon, OcpFunctions(falcon))
    assert ex.quadratic
    rng = np.random.default_rng(1)
    P = rng.normal(size=falcon.nref * (falcon.N + 1))
    params = acados_peer.stage_parameters(falcon, P, 0.1)
    W, y = ex.least_squares(params)
    ny = falcon.nx + falcon.nu
    W0, y0 = W[:ny * ny].reshape(ny, ny, order="F"), y[:ny]
    diffs = []
    for _ in range(4):
        x, u = rng.normal(size=falcon.nx), rng.normal(size=falcon.nu)
        z = np.concatenate([x, u])
        ls = 0.5 * (z - y0) @ W0 @ (z - y0)
        diffs.append(float(ex.cost(x, u, params[0])) - ls)
    assert np.ptp(diffs) < 1e-9 * max(1.0, abs(diffs[0]))
    assert ca.DM(W0).is_regular()


@pytest.mark.fast
def test_general_constraints_are_refused_by_name():
    pr = load_problem(EXAMPLES / "unicycle_obstacle.py")
    with pytest.raises(BuildError, match="only input boxes.*unicycle_obstacle"):
        acados_peer.Export(pr, OcpFunctions(pr))


def test_acados_closed_loop_tracks_like_the_exact_nmpc(falcon, build_root):
    """The generated acados solver and its C driver, on the Falcon circle at N = 5: no QP
    failure, inputs inside the boxes, MSE within 1.1x of IPOPT's closed loop, and acados'
    timers report a preparation and a feedback time for every update."""
    gen = generated_for(falcon.replace(N=5), "circle", None, build_root)
    settings = RunSettings.from_scenario(gen.problem, gen.scenario, duration=10.0)
    config = acados_peer.CONFIGS[0]
    out = acados_peer.run(gen, settings, config, build_root, min_updates=200)
    steps = settings.steps(falcon.sample_time)
    assert out["updates"] >= 200 and out["updates"] % steps == 0
    assert out["failures"] == 0 and out["inputs_inside_bounds"]
    for key in ("feedback_median_us", "preparation_median_us", "feedback_wall_median_us"):
        assert 0 < out[key] < 1e5
    exact = tracking_mse(gen.problem, simulate(gen.problem, controller_for(gen, "hard"),
                                               settings, gen.ocp))
    for label in ("X", "Y"):
        assert out["mse"][label] <= 1.1 * exact[label], (label, out["mse"], exact)
        assert out["mse"][label] >= 0.5 * exact[label], (label, out["mse"], exact)
