"""Builds an acados SQP-RTI solver of one OCP exported by `acados_peer` (run by the acados
environment's interpreter, with acados' own casadi: nothing of nmpc-codegen is imported here).

    python acados_build.py SPEC.json OUT_DIR

SPEC.json: the problem as portable CasADi tapes (`acados_peer.tape`) and the solver options.
The model functions are rebuilt from the tapes with this interpreter's casadi, so acados
derives its own Jacobians and Hessians from the same expressions. (`replay` runs with any
casadi: the tests check it against the taped functions.)"""

import json
import os
import sys

import casadi as ca
import numpy as np


def replay(tape: dict, inputs: list) -> list:
    """The outputs of the taped SX function on `inputs` (SX column vectors)."""
    work = {}
    outs = [[ca.SX(0)] * n for n in tape["n_out"]]
    for op, o, i, c in tape["ops"]:
        if op == "OP_INPUT":
            work[o[0]] = inputs[i[0]][i[1]]
        elif op == "OP_OUTPUT":
            outs[o[0]][o[1]] = work[i[0]]
        elif op == "OP_CONST":
            work[o[0]] = ca.SX(c)
        elif op == "OP_ASSIGN":
            work[o[0]] = work[i[0]]
        else:
            code = getattr(ca, op)
            if len(i) == 1:
                work[o[0]] = ca.SX.unary(code, work[i[0]])
            else:
                work[o[0]] = ca.SX.binary(code, work[i[0]], work[i[1]])
    return [ca.vertcat(*v) if v else ca.SX(0, 1) for v in outs]


def main(spec_path: str, out_dir: str) -> None:
    from acados.acados_template import AcadosModel, AcadosOcp, AcadosOcpSolver
    spec = json.loads(open(spec_path).read())
    nx, nu, npar, N = spec["nx"], spec["nu"], spec["np"], spec["N"]
    opt = spec["options"]
    x, u, p = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("p", npar)

    model = AcadosModel()
    model.name = spec["name"]
    model.x, model.u, model.p = x, u, p
    model.disc_dyn_expr = replay(spec["tapes"]["disc"], [x, u, p])[0]

    ocp = AcadosOcp()
    ocp.model = model
    ocp.dims.N = N
    ocp.parameter_values = np.zeros(npar)
    if opt["cost"] == "linear_ls":
        ny = nx + nu
        ocp.cost.cost_type = ocp.cost.cost_type_e = "LINEAR_LS"
        ocp.cost.Vx = np.vstack([np.eye(nx), np.zeros((nu, nx))])
        ocp.cost.Vu = np.vstack([np.zeros((nx, nu)), np.eye(nu)])
        ocp.cost.W, ocp.cost.yref = np.eye(ny), np.zeros(ny)
        ocp.cost.Vx_e, ocp.cost.W_e, ocp.cost.yref_e = np.eye(nx), np.eye(nx), np.zeros(nx)
    else:
        ocp.cost.cost_type = ocp.cost.cost_type_e = "EXTERNAL"
        model.cost_expr_ext_cost = replay(spec["tapes"]["cost"], [x, u, p])[0]
        model.cost_expr_ext_cost_e = replay(spec["tapes"]["cost_e"], [x, p])[0]

    ocp.constraints.lbu = np.array(spec["lbu"])
    ocp.constraints.ubu = np.array(spec["ubu"])
    ocp.constraints.idxbu = np.array(spec["idxbu"], dtype=int)
    ocp.constraints.x0 = np.zeros(nx)

    o = ocp.solver_options
    o.tf = float(spec["T"])
    o.integrator_type = "DISCRETE"
    o.nlp_solver_type = "SQP_RTI"
    o.hessian_approx = opt["hessian"]
    o.qp_solver = opt["qp_solver"]
    o.hpipm_mode = opt["hpipm_mode"]
    o.qp_solver_iter_max = opt.get("qp_iter_max", 50)
    if opt["qp_solver"].startswith("PARTIAL"):
        o.qp_solver_cond_N = opt.get("cond_N", max(1, N // 5))
    if opt["hessian"] == "EXACT":
        o.regularize_method = "PROJECT"
    ocp.code_export_directory = os.path.join(out_dir, "c_generated_code")
    json_file = os.path.join(out_dir, "acados_ocp.json")
    AcadosOcpSolver.generate(ocp, json_file=json_file)
    AcadosOcpSolver.build(ocp.code_export_directory, with_cython=False, verbose=False)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
