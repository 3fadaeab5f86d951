"""C of the model functions by CasADi's code generator, specialized for the solvers.

CasADi's output is rewritten by a fixed list of rules. Every rule counts its matches and
states when it must apply; a rule that finds nothing where its target exists is an error
naming the rule (a new CasADi that changed its output must not degrade ours silently)."""

from __future__ import annotations

import re
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import casadi as ca

from ..errors import BuildError

# Precision-generic model code: C99 math functions through <P>_M(f) (f or f##f for float),
# floating literals cast to the real type (exact in double, converted at compile time in
# float: no double arithmetic and no promotion anywhere in a float build).
MATH_FUNCTIONS = ("sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh",
                  "asinh", "acosh", "atanh", "exp", "expm1", "log", "log1p", "log10", "log2",
                  "sqrt", "cbrt", "pow", "fabs", "floor", "ceil", "fmod", "fmin", "fmax",
                  "hypot", "erf", "erfc", "copysign", "round", "trunc", "remainder")
_MATH_CALL = re.compile(r"(?<![\w.])(" + "|".join(MATH_FUNCTIONS) + r")\(")
_FLOAT_LITERAL = re.compile(r"(?<![\w.])(\d+\.\d*(?:[eE][-+]?\d+)?|\d+[eE][-+]?\d+)(?![\w.])")


@dataclass(frozen=True)
class Rewrite:
    """One rewrite of CasADi's output: `pattern` (a regular expression, or an exact string
    when `exact`) replaced by `replacement`. `required(text, functions)`: how many matches
    there must be at least (0: optional where its target is absent)."""
    name: str
    pattern: str
    replacement: str
    required: Callable[[str, int], int]
    exact: bool = False

    def apply(self, text: str, functions: int) -> str:
        if self.exact:
            count = text.count(self.pattern)
            out = text.replace(self.pattern, self.replacement)
        else:
            out, count = re.subn(self.pattern, self.replacement, text, flags=re.M)
        need = self.required(text, functions)
        if count < need:
            raise BuildError(
                f"rewriting CasADi {ca.__version__}'s C: rule {self.name!r} matched {count} "
                f"time(s), expected at least {need}; this CasADi version's output differs from "
                "what the generator knows (pin casadi as pyproject.toml does)")
        return out


SOURCE_REWRITES = (
    # CasADi's generated functions take (arg, res, iw, w, mem) and many do not use all of
    # them, which -Wextra reports; the casts mark them used (harmless where they are).
    Rewrite("unused evaluation arguments",
            r"^((?:static )?int \w+\(const casadi_real\*\* arg, casadi_real\*\* res, "
            r"casadi_int\* iw, casadi_real\* w, int mem\) ?\{)$",
            r"\1\n  (void)arg; (void)res; (void)iw; (void)w; (void)mem;",
            lambda text, n: 2 * n),
    # Our solvers pass every argument and result array, so CasADi's NULL checks on each read
    # and write are dropped (about a fifth of the instructions of a residual evaluation).
    Rewrite("argument NULL checks", r"=arg\[(\d+)\]\? arg\[\1\]\[(\d+)\] : 0;",
            r"=arg[\1][\2];", lambda text, n: 1 if "arg[0]? arg[0][" in text else 0),
    Rewrite("result NULL checks", r"if \(res\[(\d+)\]!=0\) res\[\1\]\[(\d+)\]=",
            r"res[\1][\2]=", lambda text, n: 1 if "if (res[0]!=0) res[0][" in text else 0),
    # fmax and fmin inline with C99's semantics (the other argument where one is NaN; the
    # inner choice is one maxsd/minsd, no branch on finite data): at -O2 gcc calls libm for
    # them, a call per pivot floor and Gershgorin shift of a Riccati stage. Built for size
    # (-Os), the call stays: it is the smaller code.
    *(Rewrite(f"inline {f}", f"  return {f}(x, y);\n",
              f"#if defined(__OPTIMIZE_SIZE__)\n  return {f}(x, y);\n#else\n"
              f"  return isnan(y) ? x : (x {op} y ? x : y);\n#endif\n",
              lambda text, n, f=f: 1 if f"casadi_{f}(casadi_real x" in text else 0, exact=True)
      for f, op in (("fmax", ">"), ("fmin", "<"))),
    # Logical not and if_else_zero of a real as comparisons with zero: the same values (NaN
    # is true in both), without the real-to-bool conversion -Wfloat-conversion refuses
    # (clang) in the float build of a constrained problem.
    Rewrite("logical not as a comparison", r"=\(!(a\d+)\);", r"=(\1==0);",
            lambda text, n: 0),
    Rewrite("if_else_zero as a comparison", r"=\((a\d+)\?(\w+):0\);", r"=(\1!=0?\2:0);",
            lambda text, n: 0),
    # Branch-free sign: the same values (sign(-0) is +0, which only meets products and sums),
    # and an instruction count that does not depend on the data (constant-time updates).
    Rewrite("branch-free sign", "{ return x<0 ? -1 : x>0 ? 1 : x;}",
            "{ return (casadi_real)((x > 0) - (x < 0));}",
            lambda text, n: 1 if "casadi_sign(casadi_real x)" in text else 0, exact=True),
    Rewrite("non-NULL contract in the file comment", " *   3) user code: owned by the user\n",
            " *   3) user code: owned by the user\n *   Specialized by nmpc-codegen: every "
            "argument and result must be non-NULL;\n *   CasADi's metadata functions are removed "
            "(only the evaluation functions are kept).\n", lambda text, n: 1, exact=True),
)
# The rules before "branch-free sign" match CasADi's own spelling of the math calls, so they
# run before precision_generic rewrites those.
BEFORE_PRECISION = next(i for i, r in enumerate(SOURCE_REWRITES) if r.name == "branch-free sign")
HEADER_REWRITES = (
    # The header must not define the unprefixed casadi_real / casadi_int macros: with two
    # generated headers in one translation unit, the first definition would silently win.
    Rewrite("unprefixed type macros", r"#ifndef casadi_(real|int)\n#define casadi_\1 [^\n]*\n"
            r"#endif\n\n?", "", lambda text, n: 1 if "#ifndef casadi_real" in text else 0),
)


def casadi_sources(functions: list[ca.Function], prefix: str, basename: str,
                   helpers: str | None = None) -> dict[str, str]:
    """C source and header of `functions` by CasADi's code generator, every symbol prefixed;
    CasADi's helper functions (external symbols) by `helpers` (default `prefix`: one name per
    file of a folder).

    The real type is `<prefix>_real` from `<prefix>_config.h`; integers are `int`. Inputs and
    outputs must be dense: the C reads and writes plain arrays (CasADi packs only nonzeros)."""
    for fn in functions:
        sparse = [f"input {i}" for i in range(fn.n_in()) if not fn.sparsity_in(i).is_dense()]
        sparse += [f"output {i}" for i in range(fn.n_out()) if not fn.sparsity_out(i).is_dense()]
        if sparse:
            raise BuildError(f"model function {fn.name()}: {sparse[0]} is sparse; the "
                             "generated solvers pass dense arrays (densify it)")
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{basename}.c", {
            "with_header": True, "with_export": False, "verbose": False,
            "prefix": f"{helpers or prefix}_", "casadi_real": f"{prefix}_real", "casadi_int": "int",
        })
        cg.add_include(f"{prefix}_config.h", True)
        for fn in functions:
            cg.add(fn)
        cg.generate(tmp + "/")
        source = Path(tmp, f"{basename}.c").read_text()
        header = Path(tmp, f"{basename}.h").read_text()
    n = len(functions)
    source, header = strip_metadata(source, header, [fn.name() for fn in functions],
                                    helpers or prefix)
    for rule in SOURCE_REWRITES[:BEFORE_PRECISION]:
        source = rule.apply(source, n)
    source = precision_generic(source, prefix.upper())
    for rule in SOURCE_REWRITES[BEFORE_PRECISION:]:
        source = rule.apply(source, n)
    for rule in HEADER_REWRITES:
        header = rule.apply(header, n)
    header = header.replace("casadi_real", f"{prefix}_real").replace("casadi_int", "int")
    guard = f"{prefix.upper()}_{basename.upper()}_H"
    header = (f"#ifndef {guard}\n#define {guard}\n#include \"{prefix}_config.h\"\n"
              + header + f"#endif /* {guard} */\n")
    return {f"{basename}.c": source, f"{basename}.h": header}


# CasADi's run-time interface of each function (reference counting, memory, names, sparsity,
# work sizes) and of the file (its version): the solvers call only the evaluation functions
# and take the work sizes from Python, so these are dead code in every firmware image.
METADATA_SUFFIXES = ("checkout", "release", "incref", "decref", "n_in", "n_out", "default_in",
                     "name_in", "name_out", "sparsity_in", "sparsity_out", "work", "work_bytes")
FILE_METADATA = ("_casadi_version", "_casadi_int_size", "_casadi_real_size")


def strip_metadata(source: str, header: str, names: list[str],
                   prefix: str) -> tuple[str, str]:
    """`source` and `header` without CasADi's metadata functions (METADATA_SUFFIXES of each
    function in `names`, FILE_METADATA of the file) and the sparsity patterns only they used.
    Each of them must be found: a CasADi that renamed one must not leave it in silently."""
    dead = {f"{name}_{suffix}" for name in names for suffix in METADATA_SUFFIXES}
    dead |= {prefix + "_" + name for name in FILE_METADATA}
    definition = re.compile(r"^[A-Za-z_][\w\s\*]*?\b(\w+)\(([^()]*)\)\s*\{")
    kept: list[str] = []
    removed: set[str] = set()
    lines = source.splitlines(keepends=True)
    i = 0
    while i < len(lines):
        match = definition.match(lines[i])
        if match and match.group(1) in dead:
            removed.add(match.group(1))
            depth = 0
            while True:  # to the brace that closes the body
                depth += lines[i].count("{") - lines[i].count("}")
                i += 1
                if depth == 0:
                    break
            if i < len(lines) and not lines[i].strip():
                i += 1
            continue
        kept.append(lines[i])
        i += 1
    missing = sorted(dead - removed)
    if missing:
        raise BuildError(f"rewriting CasADi {ca.__version__}'s C: no definition of {missing[0]} "
                         "to remove; this CasADi version's output differs from what the "
                         "generator knows (pin casadi as pyproject.toml does)")
    source = "".join(kept).replace("/* Configuration this file was compiled with */\n", "")
    for pattern in sorted(set(re.findall(r"^static const casadi_int (casadi_s\d+)\[", source,
                                         flags=re.M))):
        if len(re.findall(rf"\b{pattern}\b", source)) == 2:  # its #define and its definition
            source = re.sub(rf"^(#define {pattern} [^\n]*|static const casadi_int {pattern}\["
                            rf"[^\n]*)\n", "", source, flags=re.M)
    header = "".join(line for line in header.splitlines(keepends=True)
                     if not any(re.search(rf"\b{name}\(", line) for name in dead))
    return source, header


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


def casadi_work_sizes(functions: list[ca.Function],
                      sources: dict[str, str] | None = None) -> dict[str, int]:
    """Work-array sizes shared by all functions (each called with the same arrays). With
    `sources`, the C CasADi generated for them: where none of it touches the real work array
    (SX functions keep their work in local variables; sz_w counts those), its size is 1."""
    sizes = {
        "arg": max(1, max(f.sz_arg() for f in functions)),
        "res": max(1, max(f.sz_res() for f in functions)),
        "iw": max(1, max(f.sz_iw() for f in functions)),
        "w": max(1, max(f.sz_w() for f in functions)),
    }
    if sources is not None and not any(uses_work_array(text) for name, text in sources.items()
                                       if name.endswith(".c")):
        sizes["w"] = 1
    return sizes


def uses_work_array(source: str) -> bool:
    """Whether CasADi's C reads or writes its real work array `w` (an MX function's, or a call
    that passes part of it on), beyond the parameter declarations, the (void)w casts and the
    wrappers that hand it to their casadi_fN."""
    body = re.sub(r"\bcasadi_real\*\s*w\b", "", source)
    body = re.sub(r"return casadi_f\d+\(arg, res, iw, w, mem\);", "", body)
    body = body.replace("(void)w;", "")
    return re.search(r"(?<![\w>.])w\s*(\[|\+|,|\))", body) is not None
