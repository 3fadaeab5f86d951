"""Emitters: CasADi C code of model functions, Jinja2 rendering of solver templates, and
writing a generated folder (deterministically: no timestamps, sorted metadata)."""

from __future__ import annotations

import hashlib
import json
import math
import re
import tempfile
from pathlib import Path

import casadi as ca
import jinja2

from . import __version__
from .errors import UsageError
from .paths import template_root

# CasADi's generated functions take (arg, res, iw, w, mem) and many do not use all of them,
# which -Wextra reports; the casts below mark them used (harmless where they are).
_CASADI_EVAL = re.compile(
    r"^((?:static )?int \w+\(const casadi_real\*\* arg, casadi_real\*\* res, "
    r"casadi_int\* iw, casadi_real\* w, int mem\) ?\{)$", re.M)
_CASADI_MEM = re.compile(r"^(void \w+_release\(int mem\) \{)$", re.M)
# Our solvers pass every argument and result array, so CasADi's NULL checks on each read and
# write are dropped (about a fifth of the instructions of a residual evaluation).
_CASADI_READ = re.compile(r"=arg\[(\d+)\]\? arg\[\1\]\[(\d+)\] : 0;")
_CASADI_WRITE = re.compile(r"if \(res\[(\d+)\]!=0\) res\[\1\]\[(\d+)\]=")
# Precision-generic model code: C99 math functions through <P>_M(f) (f or f##f for float),
# floating literals cast to the real type (exact in double, converted at compile time in
# float: no double arithmetic and no promotion anywhere in a float build).
MATH_FUNCTIONS = ("sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh",
                  "asinh", "acosh", "atanh", "exp", "expm1", "log", "log1p", "log10", "log2",
                  "sqrt", "cbrt", "pow", "fabs", "floor", "ceil", "fmod", "fmin", "fmax",
                  "hypot", "erf", "erfc", "copysign", "round", "trunc", "remainder")
_MATH_CALL = re.compile(r"(?<![\w.])(" + "|".join(MATH_FUNCTIONS) + r")\(")
_FLOAT_LITERAL = re.compile(r"(?<![\w.])(\d+\.\d*(?:[eE][-+]?\d+)?|\d+[eE][-+]?\d+)(?![\w.])")


def casadi_sources(functions: list[ca.Function], prefix: str, basename: str) -> dict[str, str]:
    """C source and header of `functions` by CasADi's code generator, every symbol prefixed.

    The real type is `<prefix>_real` from `<prefix>_config.h`; integers are `int`. Inputs and
    outputs must be dense: the C reads and writes plain arrays (CasADi packs only nonzeros)."""
    for fn in functions:
        for i in range(fn.n_in()):
            assert fn.sparsity_in(i).is_dense(), f"{fn.name()} input {i} is sparse"
        for i in range(fn.n_out()):
            assert fn.sparsity_out(i).is_dense(), f"{fn.name()} output {i} is sparse"
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{basename}.c", {
            "with_header": True, "with_export": False, "verbose": False,
            "prefix": f"{prefix}_", "casadi_real": f"{prefix}_real", "casadi_int": "int",
        })
        cg.add_include(f"{prefix}_config.h", True)
        for fn in functions:
            cg.add(fn)
        cg.generate(tmp + "/")
        source = Path(tmp, f"{basename}.c").read_text()
        header = Path(tmp, f"{basename}.h").read_text()
    source = _CASADI_EVAL.sub(r"\1\n  (void)arg; (void)res; (void)iw; (void)w; (void)mem;", source)
    source = _CASADI_MEM.sub(r"\1\n  (void)mem;", source)
    source = _CASADI_READ.sub(r"=arg[\1][\2];", source)
    source = _CASADI_WRITE.sub(r"res[\1][\2]=", source)
    source = precision_generic(source, prefix.upper())
    # Branch-free sign: the same values (sign(-0) is +0, which only meets products and sums),
    # and an instruction count that does not depend on the data (constant-time updates).
    source = source.replace("{ return x<0 ? -1 : x>0 ? 1 : x;}",
                            "{ return (casadi_real)((x > 0) - (x < 0));}")
    source = source.replace(" *   3) user code: owned by the user\n", " *   3) user code: owned by "
                            "the user\n *   Specialized by nmpc-codegen: every argument and "
                            "result must be non-NULL.\n", 1)
    # The header must not define the unprefixed casadi_real / casadi_int macros: with two
    # generated headers in one translation unit, the first definition would silently win.
    header = re.sub(r"#ifndef casadi_(real|int)\n#define casadi_\1 [^\n]*\n#endif\n\n?", "",
                    header)
    header = header.replace("casadi_real", f"{prefix}_real").replace("casadi_int", "int")
    guard = f"{prefix.upper()}_{basename.upper()}_H"
    header = (f"#ifndef {guard}\n#define {guard}\n#include \"{prefix}_config.h\"\n"
              + header + f"#endif /* {guard} */\n")
    return {f"{basename}.c": source, f"{basename}.h": header}


def precision_generic(source: str, P: str) -> str:
    """Rewrite CasADi's C so that it computes in <P>_real throughout (see MATH_FUNCTIONS)."""
    out = []
    for line in source.splitlines(keepends=True):
        stripped = line.lstrip()
        if stripped.startswith(("/*", "*", "//", "#")):
            out.append(line)  # comments and preprocessor lines carry versions, not math
            continue
        line = _MATH_CALL.sub(lambda m: f"{P}_M({m.group(1)})(", line)
        line = _FLOAT_LITERAL.sub(lambda m: f"((casadi_real){m.group(1)})", line)
        out.append(line)
    return "".join(out)


def casadi_work_sizes(functions: list[ca.Function]) -> dict[str, int]:
    """Work-array sizes shared by all functions (each called with the same arrays)."""
    return {
        "arg": max(1, max(f.sz_arg() for f in functions)),
        "res": max(1, max(f.sz_res() for f in functions)),
        "iw": max(1, max(f.sz_iw() for f in functions)),
        "w": max(1, max(f.sz_w() for f in functions)),
    }


def c_real(value: float) -> str:
    """A double that round-trips (shortest repr), as a C constant of type `real`."""
    value = float(value)
    if math.isnan(value):
        raise ValueError("NaN constant in generated code")
    if math.isinf(value):
        return "R(INFINITY)" if value > 0 else "(-R(INFINITY))"
    text = repr(value)
    if "e" not in text and "." not in text:
        text += ".0"
    return f"R({text})"


def c_double(value: float) -> str:
    """A round-trip double literal (for code that is double only, like the harness)."""
    value = float(value)
    if math.isinf(value):
        return "INFINITY" if value > 0 else "(-INFINITY)"
    text = repr(value)
    return text + ".0" if "e" not in text and "." not in text and "n" not in text else text


def environment(solver: str) -> jinja2.Environment:
    root = template_root()
    folder = root / solver
    if not folder.is_dir():
        raise UsageError(f"templates for solver {solver!r} not found in {root}")
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader([str(folder), str(root / "common")]),
        autoescape=False, undefined=jinja2.StrictUndefined, keep_trailing_newline=True,
        trim_blocks=True, lstrip_blocks=True)
    env.filters["real"] = c_real
    env.filters["double"] = c_double
    return env


def render(env: jinja2.Environment, template: str, context: dict) -> str:
    return env.get_template(template).render(**context)


def problem_hash(parts: dict) -> str:
    """A short hash of everything that defines the generated code."""
    blob = json.dumps(parts, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def write_folder(out: Path, files: dict[str, str]) -> list[Path]:
    """Write the files; remove generated files of an earlier run that are no longer produced."""
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".nmpc_codegen_write_test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise UsageError(f"output folder {out}: not writable ({exc.strerror or exc})") from None
    manifest = out / "metadata.json"
    if manifest.exists():
        try:
            old = json.loads(manifest.read_text()).get("files", [])
        except (OSError, ValueError):
            old = []
        for name in old:
            if name not in files and (out / name).is_file():
                (out / name).unlink()
    written = []
    for name, text in sorted(files.items()):
        path = out / name
        if not path.exists() or path.read_text() != text:
            path.write_text(text)
        written.append(path)
    return written


def metadata(solver: str, problem_name: str, digest: str, settings: dict, files: list[str]) -> str:
    return json.dumps({
        "generator": "nmpc-codegen", "generator_version": __version__,
        "casadi_version": ca.__version__, "solver": solver, "problem": problem_name,
        "problem_hash": digest, "settings": settings, "files": sorted(files + ["metadata.json"]),
    }, indent=2, sort_keys=True) + "\n"


def solver_folder(solver: str, model: dict[str, str], ctx: dict, settings: dict) -> dict[str, str]:
    """The files of a generated solver folder from the solver's templates (config.h.j2,
    solver.h.j2, solver.c.j2, the common CMakeLists.txt.j2) and its CasADi model sources;
    the problem hash covers everything that defines them."""
    p = ctx["p"]
    ctx["problem_hash"] = problem_hash({
        "model": model, "settings": settings, "context": {k: str(v) for k, v in ctx.items()}})
    env = environment(solver)
    files = dict(model)
    files[f"{p}_config.h"] = render(env, "config.h.j2", ctx)
    files[f"{p}.h"] = render(env, "solver.h.j2", ctx)
    files[f"{p}.c"] = render(env, "solver.c.j2", ctx)
    files["CMakeLists.txt"] = render(env, "CMakeLists.txt.j2",
                                     {**ctx, "sources": [f"{p}.c", f"{p}_model.c"]})
    files["metadata.json"] = metadata(solver, p, ctx["problem_hash"], settings, list(files))
    return files


def harness_support(solver: str, plant: ca.Function, scenario_reference: ca.Function,
                    ctx: dict) -> dict[str, str]:
    """The harness support folder: the plant and the scenario reference in C (double), and
    the solver's harness_adapter.hpp.j2 rendered with `ctx`."""
    p = ctx["p"]
    functions = [plant, scenario_reference]
    files = casadi_sources(functions, f"{p}_harness", f"{p}_harness_model")
    files[f"{p}_harness_config.h"] = (f"#ifndef {p.upper()}_HARNESS_CONFIG_H\n"
                                      f"#define {p.upper()}_HARNESS_CONFIG_H\n"
                                      f"#include <math.h>\n"
                                      f"typedef double {p}_harness_real;\n"
                                      f"#define {p.upper()}_HARNESS_M(f) f\n#endif\n")
    ctx = {**ctx, "support_sizes": casadi_work_sizes(functions)}
    files["harness_adapter.hpp"] = render(environment(solver), "harness_adapter.hpp.j2", ctx)
    return files
