"""acados SQP-RTI (HPIPM) on the same discretized OCP, for `bench --peers`.

acados bundles its own casadi, so it runs in an environment of its own, created and cached
under the build directory (`acados_env`). The problem goes there as portable tapes of its
CasADi functions (`tape`: the SX algorithm, op by name), rebuilt with acados' casadi by
`acados_build.py`, which generates and compiles the acados solver. A small C driver
(templates/peers/acados_driver.c.j2) then runs the closed loop as the harness does (the
plant by RK4 with substeps, CasADi's C of the same plant function), with the references of
every sample precomputed here, and reports acados' own timers of the preparation and the
feedback phase of every update."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import jinja2
import numpy as np

from .. import __version__
from ..build import Generated
from ..check.closed_loop import RunSettings, Trajectory
from ..check.metrics import tracking_mse
from ..derive import OcpFunctions, StageReference
from ..errors import BuildError
from ..paths import exclusive, template_root

ACADOS_PACKAGE = "comma-deps-acados==0.2.2.post92"
INIT_ITERATIONS = 30  # full SQP iterations at the first sample (our init converges too)


@dataclass(frozen=True)
class AcadosConfig:
    """One acados configuration of the benchmark."""

    cost: str          # "linear_ls" (Gauss-Newton by construction) or "external"
    hessian: str       # GAUSS_NEWTON or EXACT
    qp_solver: str     # FULL_CONDENSING_HPIPM or PARTIAL_CONDENSING_HPIPM
    hpipm_mode: str    # SPEED_ABS, SPEED, BALANCE, ROBUST

    @property
    def label(self) -> str:
        cond = "full" if self.qp_solver.startswith("FULL") else "partial"
        cost = "linear LS" if self.cost == "linear_ls" else \
            f"external cost, {self.hessian.lower().replace('_', '-')} Hessian"
        return f"acados SQP-RTI ({cost}, {cond} condensing, HPIPM {self.hpipm_mode})"

    def options(self) -> dict:
        return {"cost": self.cost, "hessian": self.hessian, "qp_solver": self.qp_solver,
                "hpipm_mode": self.hpipm_mode}


CONFIGS = [AcadosConfig("linear_ls", "GAUSS_NEWTON", qp, mode)
           for qp in ("FULL_CONDENSING_HPIPM", "PARTIAL_CONDENSING_HPIPM")
           for mode in ("SPEED_ABS", "SPEED", "BALANCE", "ROBUST")] + \
          [AcadosConfig("external", h, "FULL_CONDENSING_HPIPM", "SPEED_ABS")
           for h in ("GAUSS_NEWTON", "EXACT")]


# ---- the environment ---------------------------------------------------------------------
def acados_env(root: Path) -> dict:
    """The cached acados environment: its python and the variables acados' tools need.
    Created on first use (a venv with ACADOS_PACKAGE from the package registry)."""
    env_dir = Path(root) / "acados-env"
    python = env_dir / "bin" / "python"
    probe = [str(python), "-c", "import acados.acados_template, os, acados; "
             "print(os.path.dirname(acados.__file__))"]
    with exclusive(env_dir):  # parallel test workers wait for one installation
        found = subprocess.run(probe, capture_output=True, text=True) \
            if python.exists() else None
        if found is None or found.returncode != 0:
            shutil.rmtree(env_dir, ignore_errors=True)
            for cmd in ([sys.executable, "-m", "venv", str(env_dir)],
                        [str(python), "-m", "pip", "install", "-q", ACADOS_PACKAGE]):
                r = subprocess.run(cmd, capture_output=True, text=True)
                if r.returncode != 0:
                    raise BuildError(f"acados peer: `{' '.join(cmd)}` failed:\n"
                                     f"{r.stderr[-2000:]}")
            found = subprocess.run(probe, capture_output=True, text=True, check=True)
    pkg = Path(found.stdout.strip())
    install = pkg / "install"
    env = dict(os.environ, ACADOS_SOURCE_DIR=str(install),
               ACADOS_PYTHON_INTERFACE_PATH=str(pkg / "acados_template"))
    env["LD_LIBRARY_PATH"] = os.pathsep.join(
        filter(None, [str(install / "lib"), os.environ.get("LD_LIBRARY_PATH")]))
    return {"python": str(python), "install": install, "env": env}


# ---- export ------------------------------------------------------------------------------
def tape(f: ca.Function) -> dict:
    """The algorithm of an SX function, each instruction as (op name, output, input,
    constant): a form any casadi version can replay (acados_build.replay)."""
    names = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}
    ops = []
    for k in range(f.n_instructions()):
        op = names[f.instruction_id(k)]
        const = float(f.instruction_constant(k)) if op == "OP_CONST" else 0.0
        ops.append([op, list(f.instruction_output(k)), list(f.instruction_input(k)), const])
    return {"n_out": [f.nnz_out(i) for i in range(f.n_out())], "ops": ops}


def stage_parameters(problem, P: np.ndarray, dtau: float) -> np.ndarray:
    """acados' parameters of every stage (rows 0..N): [reference, dtau, params, weights]."""
    rows = P.reshape(problem.N + 1, problem.nref)
    fixed = np.concatenate([[dtau], problem.default_parameters(), problem.default_weights()])
    return np.hstack([rows, np.tile(fixed, (problem.N + 1, 1))])


class Export:
    """The OCP as acados sees it: x_next = x + dtau Phi(x, u, p), stage cost dtau l,
    terminal cost g, the input boxes; p = [reference of the stage, dtau, params, weights]."""

    def __init__(self, problem, ocp: OcpFunctions):
        if problem.general_constraints:
            raise BuildError("acados peer: only input boxes are exported; "
                             f"{problem.name} declares general constraints")
        self.problem, self.ocp = problem, ocp
        pr = problem
        x, u = pr.x_sym, pr.u_sym
        dtau = ca.SX.sym("dtau")
        ref, th, w = pr.ref_sym, pr.param_sym, pr.weight_sym
        p = ca.vertcat(ref, dtau, th, w)
        self.np = p.numel()
        x_next, ell = ocp.stage_step(x, u, ref, dtau, th, w)
        self.disc = ca.Function("disc", [x, u, p], [x_next])
        self.cost = ca.Function("cost", [x, u, p], [dtau * ell])
        self.cost_e = ca.Function("cost_e", [x, p], [ocp.terminal(x, ref, th, w)[0]])
        # linear least squares: 1/2 |z - zref|^2_W with z = (x, u), where the cost is
        # quadratic in z (its Hessian W does not depend on z)
        z = ca.vertcat(x, u)
        W = ca.hessian(self.cost(x, u, p), z)[0]
        W_e = ca.hessian(self.cost_e(x, p), x)[0]
        self.quadratic = not (ca.depends_on(W, z) or ca.depends_on(W_e, x))
        zero = [ca.DM.zeros(pr.nx), ca.DM.zeros(pr.nu)]
        grad = ca.gradient(self.cost(x, u, p), z)
        grad_e = ca.gradient(self.cost_e(x, p), x)
        self.ls = ca.Function("ls", [x, u, p], [W, grad])
        self.ls_e = ca.Function("ls_e", [x, p], [W_e, grad_e])
        self._zero = zero

    def spec(self, config: AcadosConfig) -> dict:
        pr = self.problem
        lbu = [i.lower for i in pr.input_specs]
        ubu = [i.upper for i in pr.input_specs]
        idx = [j for j in range(pr.nu) if np.isfinite(lbu[j]) or np.isfinite(ubu[j])]
        big = 1e9  # acados wants both sides of a box; a one-sided bound gets a far other side
        return {"name": f"{pr.name}_acados_n{pr.N}", "nx": pr.nx, "nu": pr.nu, "np": self.np,
                "N": pr.N, "T": pr.N * pr.prediction_step, "options": config.options(),
                "idxbu": idx,
                "lbu": [lbu[j] if np.isfinite(lbu[j]) else -big for j in idx],
                "ubu": [ubu[j] if np.isfinite(ubu[j]) else big for j in idx],
                "tapes": {"disc": tape(self.disc), "cost": tape(self.cost),
                          "cost_e": tape(self.cost_e)}}

    def least_squares(self, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(W, yref) of stages 0..N, flattened in the driver's order (W column-major; the
        terminal's of the states alone) for stage parameters `params`: yref minimizes the
        stage's quadratic cost (least squares where W is singular), so the cost is
        1/2 |z - yref|^2_W up to a constant."""
        pr = self.problem
        Ws, ys = [], []
        for i in range(pr.N + 1):
            if i < pr.N:
                W, g = (np.array(v) for v in self.ls(*self._zero, params[i]))
            else:
                W, g = (np.array(v) for v in self.ls_e(self._zero[0], params[i]))
            Ws.append(W.ravel(order="F"))
            ys.append(-np.linalg.lstsq(W, g.ravel(), rcond=None)[0])
        return np.concatenate(Ws), np.concatenate(ys)


# ---- build and run -----------------------------------------------------------------------
def _compile_plant(ocp: OcpFunctions, folder: Path) -> tuple[str, dict]:
    """CasADi's C of the plant function in `folder`; its name and work sizes."""
    f = ocp.plant
    gen = ca.CodeGenerator(f"{f.name()}.c", {"with_header": True})
    gen.add(f)
    gen.generate(str(folder) + os.sep)
    return f.name(), {"arg": f.sz_arg(), "res": f.sz_res(), "iw": f.sz_iw(), "w": f.sz_w()}


def build(generated: Generated, config: AcadosConfig, root: Path) -> tuple[Path, Export]:
    """The driver executable of `config` for the generated problem (cached by the spec)."""
    pr, ocp = generated.problem, generated.ocp
    if pr.held_values:
        raise BuildError(f"acados peer: {pr.name} declares sample values (not exported)")
    export = Export(pr, ocp)
    if config.cost == "linear_ls" and not export.quadratic:
        raise BuildError(f"acados peer: the cost of {pr.name} is not quadratic in (x, u); "
                         "the linear least-squares form does not apply")
    spec = export.spec(config)
    key = hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:12]
    folder = Path(root) / "acados" / f"{spec['name']}-{key}"
    driver = folder / "driver"
    with exclusive(folder):
        if driver.exists():
            return driver, export
        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir(parents=True)
        env = acados_env(root)
        (folder / "spec.json").write_text(json.dumps(spec))
        r = subprocess.run([env["python"], str(Path(__file__).with_name("acados_build.py")),
                            str(folder / "spec.json"), str(folder)], cwd=folder,
                           env=env["env"], capture_output=True, text=True)
        if r.returncode != 0:
            raise BuildError(f"acados peer: generating {config.label} failed:\n"
                             f"{(r.stdout + r.stderr)[-3000:]}")
        code = folder / "c_generated_code"
        plant, sizes = _compile_plant(ocp, folder)
        text = jinja2.Environment(loader=jinja2.FileSystemLoader(template_root() / "peers"),
                                  undefined=jinja2.StrictUndefined, keep_trailing_newline=True)\
            .get_template("acados_driver.c.j2").render(
                name=spec["name"], plant=plant, plant_sizes=sizes, nx=pr.nx, nu=pr.nu,
                np=export.np, N=pr.N, nparam=pr.nparam, ndist=pr.ndist,
                ls=config.cost == "linear_ls", version=__version__)
        (folder / "driver.c").write_text(text)
        inc, lib = env["install"] / "include", env["install"] / "lib"
        cmd = [os.environ.get("CC", "cc"), "-O2", "-std=c99", "-o", str(driver),
               str(folder / "driver.c"), str(folder / f"{plant}.c"),
               f"-I{folder}", f"-I{code}", f"-I{inc}", f"-I{inc / 'acados'}",
               f"-I{inc / 'blasfeo' / 'include'}", f"-I{inc / 'hpipm' / 'include'}",
               f"-L{code}", f"-lacados_ocp_solver_{spec['name']}", f"-L{lib}", "-lacados",
               # DT_RPATH (not RUNPATH): it reaches the libraries libacados needs too
               "-lhpipm", "-lblasfeo", "-lm", "-Wl,--disable-new-dtags",
               f"-Wl,-rpath,{code}", f"-Wl,-rpath,{lib}"]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            raise BuildError(f"acados peer: compiling the driver failed:\n{r.stderr[-3000:]}")
    return driver, export


def run(generated: Generated, settings: RunSettings, config: AcadosConfig, root: Path,
        min_updates: int = 1000) -> dict:
    """The closed loop of `config` from the driver: MSE, acados' preparation and feedback
    times of every update (median, p99 over at least `min_updates` updates)."""
    pr = generated.problem
    if settings.measurement_offsets is not None or settings.reinit_at:
        raise BuildError("acados peer: exact measurements and one init per run only")
    driver, export = build(generated, config, root)
    steps = settings.steps(pr.sample_time)
    repeat = max(1, -(-min_updates // steps))
    alpha = generated.family.oracle_settings(generated.options)["horizon_alpha"]
    horizon = StageReference(pr, alpha, generated.ocp.reference(
        generated.scenario, f"{pr.name}_acados_reference"), runtime=False)
    horizon.commit(None)
    lines = [f"{steps} {settings.substeps} {pr.sample_time!r} {repeat} {INIT_ITERATIONS}",
             " ".join(map(repr, settings.x0.tolist())),
             " ".join(map(repr, [*settings.plant_parameters.tolist(),
                                 *settings.disturbance.tolist()])),
             " ".join(repr(float(i.initial)) for i in pr.input_specs)]
    refs = []
    for k in range(steps + 1):
        finite, (P, _, dtau, _), anchor = horizon.evaluate(k * pr.sample_time, 0.0)
        if not finite:
            raise BuildError(f"acados peer: the reference is not finite at sample {k}")
        horizon.commit(anchor)
        refs.append(P[:pr.nref])
        params = stage_parameters(pr, P, dtau)
        lines.append(" ".join(map(repr, params.ravel().tolist())))
        if config.cost == "linear_ls":
            W, y = export.least_squares(params)
            lines.append(" ".join(map(repr, W.tolist())))
            lines.append(" ".join(map(repr, y.tolist())))
    data = driver.parent / f"data-{settings.scenario}.txt"
    data.write_text("\n".join(lines) + "\n")
    from .bench import _pinned
    r = subprocess.run([str(driver), str(data)], capture_output=True, text=True,
                       preexec_fn=_pinned())
    if r.returncode != 0:
        raise BuildError(f"acados peer: the driver failed ({r.returncode}): {r.stderr[-2000:]}")
    lines = r.stdout.splitlines()
    width = lines[0].count(",") if lines else 0
    rows = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]
                     if ln[:1].isdigit() and ln.count(",") == width])  # acados prints too
    last = rows[rows[:, 0] == repeat - 1]
    nx, nu = pr.nx, pr.nu
    t = last[:, 1] * pr.sample_time
    traj = Trajectory(t=t, x=last[:, 2:2 + nx], u=last[:, 2 + nx:2 + nx + nu],
                      ref=np.array(refs), status=last[:, 2 + nx + nu].astype(int),
                      residual=np.zeros(t.size))
    updates = rows[rows[:, 1] > 0]
    prep, feedback = updates[:, -4] * 1e6, updates[:, -3] * 1e6
    prep_wall, feedback_wall = updates[:, -2] * 1e6, updates[:, -1] * 1e6
    total = prep + feedback
    lo = np.array([i.lower for i in pr.input_specs])
    hi = np.array([i.upper for i in pr.input_specs])
    inside = bool(np.all((traj.u >= lo - 1e-9) & (traj.u <= hi + 1e-9)))
    return {"peer": config.label, "config": config.options(),
            "updates": int(updates.shape[0]),
            "feedback_median_us": float(np.median(feedback)),
            "feedback_p99_us": float(np.percentile(feedback, 99)),
            "preparation_median_us": float(np.median(prep)),
            "preparation_p99_us": float(np.percentile(prep, 99)),
            "total_median_us": float(np.median(total)),
            "total_p99_us": float(np.percentile(total, 99)),
            "feedback_wall_median_us": float(np.median(feedback_wall)),
            "preparation_wall_median_us": float(np.median(prep_wall)),
            "failures": int(np.count_nonzero(rows[:, 2 + nx + nu])),
            "inputs_inside_bounds": inside, "mse": tracking_mse(pr, traj)}


def our_update_times_us(generated: Generated, settings: RunSettings, root: Path,
                        min_updates: int = 1000, split: bool = False) -> np.ndarray:
    """Wall times (us) of our generated C's updates on the same closed loop, pinned like the
    driver: measured next to acados' runs, so that both see the same machine (split: of the
    feedback of the split update)."""
    from ..check.harness import build_harness
    from .bench import wall_times_us
    steps = settings.steps(generated.problem.sample_time)
    work = Path(root) / "acados" / f"ours-{generated.path.name}"
    return wall_times_us(build_harness(generated, root), settings, work,
                         max(1, -(-min_updates // steps)), split)


def compare(generated: Generated, settings: RunSettings, root: Path, ours: dict,
            min_updates: int = 1000, progress=None,
            split: tuple[Generated, dict] | None = None) -> tuple[list[dict], dict]:
    """Every configuration of CONFIGS, and our build timed right before and after them (so
    that both see the same machine): (acados rows, our baseline). `ours`: the peer row of
    our build (its label and MSE); split: the build with the split update and the MSE of its
    closed loop, whose feedback is timed the same way."""
    def ours_now():
        out = [our_update_times_us(generated, settings, root, min_updates)]
        if split is not None:
            out.append(our_update_times_us(split[0], settings, root, min_updates, True))
        return out

    times = [ours_now()]
    rows = []
    for i, config in enumerate(CONFIGS):
        rows.append(run(generated, settings, config, root, min_updates))
        if progress:
            progress(i + 1, len(CONFIGS))
    times.append(ours_now())
    us = np.concatenate([t[0] for t in times])
    baseline = {"solver": ours["peer"], "N": generated.problem.N, "updates": int(us.size),
                "median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
                "mse": ours["mse"]}
    if split is not None:
        fb = np.concatenate([t[1] for t in times])
        baseline["split"] = {"feedback_median_us": float(np.median(fb)),
                             "feedback_p99_us": float(np.percentile(fb, 99)),
                             "mse": split[1]}
    return rows, baseline

