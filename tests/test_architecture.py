"""The shape of the tree: stages import only the stages before them, no code outside a
family's own module asks which family it is, a new family is one module plus one template
folder (shown by registering a minimal one here), and the declarations behave as values."""

import ast
import io
import math
import tokenize
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from codegen import Problem, ProblemError, Scenario, solvers
from codegen.build import generate
from codegen.check.closed_loop import RunSettings, simulate
from codegen.solvers.base import SolverFamily, merge_options, setting, validate_settings
from codegen.status import NOT_INITIALIZED, OK
from conftest import ROOT

PACKAGE = ROOT / "codegen"
# The pipeline: a module may import from its own stage and the stages before it.
STAGES = ["foundation", "problem", "derive", "solvers", "emit", "build", "planning", "check",
          "campaign", "studies", "cli"]
FOUNDATION = {"__init__", "errors", "markdown", "paths", "status", "vec"}


def _stage(module: str) -> str:
    parts = module.split(".")
    if len(parts) == 1 or parts[1] in FOUNDATION or parts[1].startswith("__"):
        return "foundation"
    return parts[1]


def _imports(path: Path, module: str) -> list[str]:
    tree = ast.parse(path.read_text())
    out = []
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = package[:len(package) - node.level + 1]
            target = ".".join(base + ([node.module] if node.module else []))
            if node.module is None:  # from . import x
                out += [f"{target}.{a.name}" for a in node.names]
            else:
                out.append(target)
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith(
                "codegen"):
            out.append(node.module)
        elif isinstance(node, ast.Import):
            out += [a.name for a in node.names if a.name.startswith("codegen")]
    return out


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        yield path, ".".join(parts)


@pytest.mark.fast
def test_stages_import_only_earlier_stages():
    bad = []
    for path, module in _modules():
        if module == "codegen":
            continue  # the package's public face re-exports the user's API
        here = STAGES.index(_stage(module))
        for target in _imports(path, module):
            if not target.startswith("codegen"):
                continue
            there = STAGES.index(_stage(target))
            if there > here:
                bad.append(f"{module} ({STAGES[here]}) imports {target} ({STAGES[there]})")
    assert not bad, "\n".join(bad)


@pytest.mark.fast
def test_build_does_not_import_the_studies():
    import subprocess
    import sys
    code = ("import sys, codegen.build; sys.exit(any(m.startswith('codegen.studies') or "
            "m.startswith('codegen.check') for m in sys.modules))")
    assert subprocess.run([sys.executable, "-c", code], cwd=ROOT).returncode == 0


@pytest.mark.fast
def test_no_code_outside_a_family_names_it():
    """A family's name appears (as a string) only in its own package and in the report
    modules it declares."""
    names = {f.name for f in solvers.families()}
    owned = {}
    for fam in solvers.families():
        owned[fam.name] = {PACKAGE / "solvers" / fam.name}
        for path, _, _ in fam.reports.values():
            module = path.split(":")[0]
            owned[fam.name].add(ROOT / (module.replace(".", "/") + ".py"))
    bad = []
    for path, _ in _modules():
        tokens = tokenize.generate_tokens(io.StringIO(path.read_text()).readline)
        for tok in tokens:
            if tok.type != tokenize.STRING:
                continue
            try:
                value = ast.literal_eval(tok.string)
            except (ValueError, SyntaxError):
                continue
            if value in names and not any(path == o or o in path.parents
                                          for o in owned[value]):
                bad.append(f"{path.relative_to(ROOT)}:{tok.start[0]}: {value!r}")
    assert not bad, "\n".join(bad)


@pytest.mark.fast
def test_replace_copies_the_declarations(falcon):
    short = falcon.replace(N=5)
    before = (falcon.nparam, falcon.nweight, len(falcon.constraints), len(falcon.scenarios))
    short.parameter("extra", 1.0)
    short.weight("W2", [1.0])
    short.constrain(short.x_sym[3], upper=2.0, name="surge limit")
    short.add_scenario(Scenario("more", falcon.scenario("circle").reference, [0] * 6, 1.0))
    short.solver_options["zeta"] = 3.0
    assert (falcon.nparam, falcon.nweight, len(falcon.constraints),
            len(falcon.scenarios)) == before
    assert "zeta" not in falcon.solver_options and falcon.N == 10 and short.N == 5


@pytest.mark.fast
def test_validate_changes_nothing():
    from malformed import one_state
    ocp = one_state(name="plain")
    snapshot = {k: (v.copy() if isinstance(v, (list, dict)) else v) for k, v in
                vars(ocp).items()}
    ocp.validate()
    assert {k: v for k, v in vars(ocp).items()} == snapshot
    assert ocp._terminal_cost is None and float(ca.DM(ocp.terminal_cost)) == 0.0


@pytest.mark.fast
def test_input_bounds_are_box_constraints(falcon):
    boxes = [c for c in falcon.constraints if c.is_input_box]
    assert [c.input_index for c in boxes] == [0, 1, 2]
    assert all(c.lower == (-500.0,) and c.upper == (500.0,) for c in boxes)
    assert falcon.general_constraints == []
    ocp = Problem("late", 0.1, 3)
    x = ocp.state("x")
    u = ocp.input("u")
    ocp.constrain(u, -2.0, 3.0)  # the same as input("u", -2, 3)
    assert (ocp.input_specs[0].lower, ocp.input_specs[0].upper, ocp.input_specs[0].initial) \
        == (-2.0, 3.0, 0.5)
    with pytest.raises(ProblemError, match="already bounded"):
        ocp.constrain(u, -1.0, 1.0)
    del x


@pytest.mark.fast
def test_settings_document_their_constraints():
    fam = solvers.get("cgmres")
    opts = fam.presets["robust"]
    validate_settings(opts)
    from dataclasses import fields, replace
    for f in fields(opts):
        assert f.metadata.get("doc"), f"{f.name} has no documentation"
    with pytest.raises(ProblemError, match="mu_floor = 2"):
        validate_settings(replace(opts, mu_floor=2))


# ---- a minimal family: registered here, generated, compiled, run in the harness ----------
HOLD_TEMPLATES = {
    "config.h.j2": """{% extends "config_base.h.j2" %}
""",
    "solver.h.j2": """/* {{ p }}.h: the hold-the-input controller (a minimal family of the tests). */
#ifndef {{ P }}_H
#define {{ P }}_H
{% import "api.h.j2" as api with context %}
#include "{{ p }}_config.h"
#ifdef __cplusplus
extern "C" {
#endif
{{ api.status_defines() }}
typedef unsigned long {{ p }}_tick;
typedef struct {
    unsigned magic;
    int initialized;
    {{ p }}_real level[{{ P }}_NU];
} {{ p }}_workspace;
void {{ p }}_setup({{ p }}_workspace *ws);
{{ p }}_status {{ p }}_set_parameter({{ p }}_workspace *ws, int index, {{ p }}_real value);
{{ p }}_status {{ p }}_set_weight({{ p }}_workspace *ws, int index, {{ p }}_real value);
{{ p }}_status {{ p }}_init({{ p }}_workspace *ws, {{ p }}_real t, const {{ p }}_real x[{{ P }}_NX], {{ p }}_real u[{{ P }}_NU]);
{{ p }}_status {{ p }}_update({{ p }}_workspace *ws, {{ p }}_real t, const {{ p }}_real x[{{ P }}_NX], {{ p }}_real u[{{ P }}_NU]);
{{ p }}_status {{ p }}_init_tick({{ p }}_workspace *ws, {{ p }}_tick k, const {{ p }}_real x[{{ P }}_NX], {{ p }}_real u[{{ P }}_NU]);
{{ p }}_status {{ p }}_update_tick({{ p }}_workspace *ws, {{ p }}_tick k, const {{ p }}_real x[{{ P }}_NX], {{ p }}_real u[{{ P }}_NU]);
void {{ p }}_stage_times(const {{ p }}_workspace *ws, {{ p }}_real t, {{ p }}_real times[{{ P }}_N + 1]);
{{ p }}_real {{ p }}_residual_norm(const {{ p }}_workspace *ws);
{{ api.status_string_declaration() }}
#ifdef __cplusplus
}
#endif
#endif
""",
    "solver.c.j2": """/* {{ p }}.c: hold the inputs at a level set at init (the middle of the bounds). */
{% import "api.h.j2" as api with context %}
#include "{{ p }}.h"
#include "{{ p }}_kernels.h"
static const real level[{{ P }}_NU] = { {% for i in inputs %}{{ i.initial | real }}{{ ", " if not loop.last }}{% endfor %} };
void {{ p }}_setup({{ p }}_workspace *ws) { if (ws) { ws->magic = 1u; ws->initialized = 0; } }
{{ p }}_status {{ p }}_set_parameter({{ p }}_workspace *ws, int index, real value)
{ (void)ws; (void)index; (void)value; return {{ P }}_OK; }
{{ p }}_status {{ p }}_set_weight({{ p }}_workspace *ws, int index, real value)
{ (void)ws; (void)index; (void)value; return {{ P }}_OK; }
static {{ p }}_status hold({{ p }}_workspace *ws, const real *x, real *u)
{
    copy(u, level, {{ P }}_NU);
    if (!ws || !x || !ws->initialized) { return {{ P }}_NOT_INITIALIZED; }
    return all_finite(x, {{ P }}_NX) ? {{ P }}_OK : {{ P }}_NONFINITE_INPUT;
}
{{ p }}_status {{ p }}_init({{ p }}_workspace *ws, real t, const real x[{{ P }}_NX], real u[{{ P }}_NU])
{ (void)t; if (ws) { ws->initialized = 1; } return hold(ws, x, u); }
{{ p }}_status {{ p }}_update({{ p }}_workspace *ws, real t, const real x[{{ P }}_NX], real u[{{ P }}_NU])
{ (void)t; return hold(ws, x, u); }
{{ p }}_status {{ p }}_init_tick({{ p }}_workspace *ws, {{ p }}_tick k, const real x[{{ P }}_NX], real u[{{ P }}_NU])
{ (void)k; if (ws) { ws->initialized = 1; } return hold(ws, x, u); }
{{ p }}_status {{ p }}_update_tick({{ p }}_workspace *ws, {{ p }}_tick k, const real x[{{ P }}_NX], real u[{{ P }}_NU])
{ (void)k; return hold(ws, x, u); }
void {{ p }}_stage_times(const {{ p }}_workspace *ws, real t, real times[{{ P }}_N + 1])
{ int i; (void)ws; for (i = 0; i <= {{ P }}_N; ++i) { times[i] = t; } }
real {{ p }}_residual_norm(const {{ p }}_workspace *ws) { (void)ws; return R(0.0); }
{{ api.status_string_definition() }}
""",
    "harness_adapter.hpp.j2": """{% extends "harness_adapter_base.hpp.j2" %}
{% block controller %}
    void get_solution(double *U, double *Udot) const { U[0] = 0.0; Udot[0] = 0.0; }
    int set_solution(const double *, const double *) { return 0; }
    long long time_residual(int) { return 0; }
    void get_state(double *state) const { state[0] = 0.0; }
    int set_state(const double *) { return 0; }
{% endblock %}
""",
}


class HoldController:
    def __init__(self, problem):
        self.u = np.array([i.initial for i in problem.input_specs])
        self.initialized, self.residual_norm = False, 0.0

    def init(self, t, x):
        self.initialized = True
        return self.update(t, x)

    def update(self, t, x):
        if not self.initialized:
            return self.u.copy(), NOT_INITIALIZED
        return self.u.copy(), OK if np.all(np.isfinite(x)) else 1

    def get_state(self):
        return np.zeros(1)


def _hold_family(template_dir: Path):
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class HoldOptions:
        unused: int = setting(0, "nothing", kind="integer", minimum=0)

    class HoldFamily(SolverFamily):
        name = "hold"
        summary = "holds every input at its initial value (a test family)"
        presets = {"default": HoldOptions()}
        default_preset = "default"

        @property
        def template_dir(self):
            return template_dir

        def priority(self, problem):
            return 0 if problem.name != "held" else 9

        def options_for(self, problem, preset=None, single_precision=False, **overrides):
            opts, _ = merge_options(self, problem, preset, overrides)
            validate_settings(opts)
            return opts

        def solution_size(self, problem, options):
            return 1

        def controller(self, problem, options, ocp, scenario):
            return HoldController(problem)

        def model_functions(self, problem, options, ocp, scenario):
            return [ocp.plant]

        def context(self, problem, options, ocp, scenario, preset):
            return {"constants": [], "state_size": 1, "solution_size": 1}

    return HoldFamily()


def test_a_new_family_is_one_module_and_one_template_folder(tmp_path, build_root):
    from codegen.check.verify import run_c
    templates = tmp_path / "hold"
    templates.mkdir()
    for name, text in HOLD_TEMPLATES.items():
        (templates / name).write_text(text)
    family = solvers.register(_hold_family(templates))
    try:
        ocp = Problem("held", 0.1, 4)
        x, v = ocp.states(["x", "v"])
        a = ocp.input("a", -1.0, 3.0)
        xd = ocp.references(["xd"])[0]
        ocp.set_dynamics([v, a - 0.5 * v])
        ocp.set_stage_cost((x - xd) ** 2 + a ** 2)
        ocp.tracking_error("x", "x", "xd")
        ocp.add_scenario(Scenario("step", lambda t: [1.0], [0.0, 0.0], 2.0))
        assert solvers.family_for(ocp) is family  # its priority claims the problem
        gen = generate(ocp, tmp_path / "out")
        assert gen.family is family and (tmp_path / "out" / "held_kernels.h").exists()
        settings = RunSettings.from_scenario(ocp, ocp.scenario("step"))
        c = run_c(gen, settings, build_root)
        py = simulate(ocp, gen.controller(), settings, gen.ocp)
        np.testing.assert_array_equal(c.u, py.u)
        np.testing.assert_allclose(c.x, py.x, rtol=1e-12)
        assert np.all(c.u == 1.0) and math.isclose(c.x[-1, 1], 2.0 * (1 - math.exp(-1.0)),
                                                   rel_tol=0.01)
        from codegen.cli import main
        assert main(["build", str(ROOT / "examples" / "falcon_cgmres.py"), "--solver", "hold",
                     "-o", str(tmp_path / "refused")]) == 2  # it cannot solve the Falcon
    finally:
        solvers.unregister("hold")
    assert "hold" not in {f.name for f in solvers.families()}


@pytest.mark.fast
def test_every_rewrite_of_casadis_output_must_find_its_target(falcon):
    """A CasADi whose output changed must not degrade ours silently: a rule that finds
    nothing where its target exists names itself."""
    from codegen.derive import OcpFunctions
    from codegen.emit.casadi_c import SOURCE_REWRITES, casadi_sources
    from codegen.errors import BuildError
    ocp = OcpFunctions(falcon)
    files = casadi_sources([ocp.residual, ocp.cost], "falcon_cgmres", "falcon_cgmres_model")
    source = files["falcon_cgmres_model.c"]
    assert "arg[0]?" not in source and "non-NULL" in source  # every rule applied
    nulls = next(r for r in SOURCE_REWRITES if r.name == "argument NULL checks")
    with pytest.raises(BuildError, match="rule 'argument NULL checks' matched 0 time"):
        nulls.apply("a=arg[0]? arg[0][1] :0;", 2)  # a changed spelling of the same check


@pytest.mark.fast
def test_casadis_metadata_functions_are_removed_and_must_be_found(falcon):
    """Only the evaluation functions stay (the metadata is dead code in a firmware image), and
    a metadata function CasADi no longer emits under its known name is an error."""
    from codegen.derive import OcpFunctions
    from codegen.emit.casadi_c import METADATA_SUFFIXES, casadi_sources, strip_metadata
    from codegen.errors import BuildError
    ocp = OcpFunctions(falcon)
    files = casadi_sources([ocp.residual, ocp.cost], "falcon_cgmres", "falcon_cgmres_model")
    for text in files.values():
        for suffix in METADATA_SUFFIXES:
            assert f"falcon_cgmres_cost_{suffix}(" not in text
        assert "casadi_version" not in text and "falcon_cgmres_cost(" in text
    assert "casadi_s0" not in files["falcon_cgmres_model.c"]  # the sparsity patterns they used
    with pytest.raises(BuildError, match="no definition of p_"):
        strip_metadata("int p_f_n_out(void) { return 1;}\n", "", ["p_f"], "p")


@pytest.mark.fast
def test_work_array_is_sized_only_where_casadis_c_uses_it(falcon):
    """SX functions keep their work in C locals (sz_w counts them): the workspace's work array
    shrinks to one real. An MX function's C indexes the array and passes parts of it on: it
    keeps sz_w."""
    import casadi as ca
    from codegen.derive import OcpFunctions
    from codegen.emit.casadi_c import casadi_sources, casadi_work_sizes, uses_work_array
    ocp = OcpFunctions(falcon)
    sx = [ocp.residual_lin, ocp.riccati_backward("exact")]
    files = casadi_sources(sx, "falcon_cgmres", "falcon_cgmres_model")
    assert not uses_work_array(files["falcon_cgmres_model.c"])
    assert casadi_work_sizes(sx)["w"] > 100 and casadi_work_sizes(sx, files)["w"] == 1
    x = ca.MX.sym("x", 3)
    inner = ca.Function("inner", [x], [ca.sin(x) * 2])
    mx = ca.Function("outer", [x], [inner(x) + ca.mtimes(ca.DM.ones(3, 3), inner(x * x))])
    mx_files = casadi_sources([mx], "t", "t_model")
    assert uses_work_array(mx_files["t_model.c"])
    assert casadi_work_sizes([mx], mx_files)["w"] == mx.sz_w() > 1
