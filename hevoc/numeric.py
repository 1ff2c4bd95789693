"""Numpy evaluation of CasADi SX Functions: the same model, on whole arrays at numpy speed.

:func:`numpy_function` reads the algorithm of an SX Function (its list of scalar
instructions) and writes it out as straight-line Python over numpy arrays. The result
evaluates the *same* expression graph as CasADi -- nothing is re-derived by hand -- on
inputs of any (broadcastable) shape, which is what grid methods (dynamic programming,
ECMS sweeps) need: CasADi's own ``Function.map`` pays for converting every array to a
DM and back, which dominates on hundreds of thousands of points.

Examples
--------
>>> import casadi as ca, numpy as np
>>> x = ca.SX.sym("x"); y = ca.SX.sym("y", 2)
>>> f = ca.Function("f", [x, y], [ca.sqrt(x) * y[1] + ca.fmax(y[0], 0), x**2])
>>> g = numpy_function(f)
>>> a, b = g(np.array([1.0, 4.0]), np.array([[-1.0, 2.0], [3.0, 3.0]]))
>>> a.tolist(), b.tolist()
([3.0, 8.0], [1.0, 16.0])
"""

from __future__ import annotations

import hashlib
import re

import casadi as ca
import numpy as np

__all__ = ["numpy_function", "array_function", "scalar_source", "compiled_scalar", "LANES", "lanes_source",
           "compiled_map", "unique_below"]

_BINARY = {
    ca.OP_ADD: "({a} + {b})",
    ca.OP_SUB: "({a} - {b})",
    ca.OP_MUL: "({a} * {b})",
    ca.OP_DIV: "({a} / {b})",
    ca.OP_POW: "np.power({a}, {b})",
    ca.OP_CONSTPOW: "np.power({a}, {b})",
    ca.OP_FMIN: "np.minimum({a}, {b})",
    ca.OP_FMAX: "np.maximum({a}, {b})",
    ca.OP_LT: "np.less({a}, {b}).astype(float)",
    ca.OP_LE: "np.less_equal({a}, {b}).astype(float)",
    ca.OP_EQ: "np.equal({a}, {b}).astype(float)",
    ca.OP_NE: "np.not_equal({a}, {b}).astype(float)",
    ca.OP_AND: "np.logical_and({a} != 0, {b} != 0).astype(float)",
    ca.OP_OR: "np.logical_or({a} != 0, {b} != 0).astype(float)",
    ca.OP_IF_ELSE_ZERO: "np.where({a} != 0, {b}, 0.0)",
    ca.OP_ATAN2: "np.arctan2({a}, {b})",
    ca.OP_FMOD: "np.fmod({a}, {b})",
    ca.OP_COPYSIGN: "np.copysign({a}, {b})",
    ca.OP_HYPOT: "np.hypot({a}, {b})",
}
_UNARY = {
    ca.OP_ASSIGN: "{a}",
    ca.OP_NEG: "(-{a})",
    ca.OP_SQ: "({a} * {a})",
    ca.OP_TWICE: "(2.0 * {a})",
    ca.OP_INV: "(1.0 / {a})",
    ca.OP_SQRT: "np.sqrt({a})",
    ca.OP_EXP: "np.exp({a})",
    ca.OP_LOG: "np.log({a})",
    ca.OP_SIN: "np.sin({a})",
    ca.OP_COS: "np.cos({a})",
    ca.OP_TAN: "np.tan({a})",
    ca.OP_ASIN: "np.arcsin({a})",
    ca.OP_ACOS: "np.arccos({a})",
    ca.OP_ATAN: "np.arctan({a})",
    ca.OP_SINH: "np.sinh({a})",
    ca.OP_COSH: "np.cosh({a})",
    ca.OP_TANH: "np.tanh({a})",
    ca.OP_ASINH: "np.arcsinh({a})",
    ca.OP_ACOSH: "np.arccosh({a})",
    ca.OP_ATANH: "np.arctanh({a})",
    ca.OP_FABS: "np.abs({a})",
    ca.OP_SIGN: "np.sign({a})",
    ca.OP_FLOOR: "np.floor({a})",
    ca.OP_CEIL: "np.ceil({a})",
    ca.OP_NOT: "np.logical_not({a} != 0).astype(float)",
    ca.OP_LOG1P: "np.log1p({a})",
    ca.OP_EXPM1: "np.expm1({a})",
}
_OP_NAMES = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}


def _translate(f, lines, binary, unary, const, source) -> dict:
    """Append one line per instruction of the SX Function ``f`` to ``lines``; return the names
    holding the outputs, keyed by (output, nonzero). ``const`` formats a constant, ``source``
    names the argument of an input instruction; ``binary``/``unary`` map operations to templates."""
    outs = {}
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        o = f.instruction_output(k)
        i = f.instruction_input(k)
        if op == ca.OP_CONST:
            lines.append(f"    w{o[0]} = {const(float(f.instruction_constant(k)))}")
        elif op == ca.OP_INPUT:
            lines.append(f"    w{o[0]} = {source(i)}")
        elif op == ca.OP_OUTPUT:
            # work variables are reused: capture the value now
            name = f"o{o[0]}_{o[1]}"
            lines.append(f"    {name} = w{i[0]}")
            outs[(o[0], o[1])] = name
        elif op in binary:
            lines.append(f"    w{o[0]} = " + binary[op].format(a=f"w{i[0]}", b=f"w{i[1]}"))
        elif op in unary:
            lines.append(f"    w{o[0]} = " + unary[op].format(a=f"w{i[0]}"))
        else:
            raise NotImplementedError(
                f"CasADi operation {_OP_NAMES.get(op, op)} in '{f.name()}' is not supported by the "
                "numpy/compiled evaluation; write the model with elementary operations (no external calls)"
            )
    return outs


def _scalar_constant(v: float) -> str:
    if np.isnan(v):
        return "math.nan"
    if np.isinf(v):
        return "math.inf" if v > 0 else "-math.inf"
    return repr(v)


def numpy_function(f: ca.Function):
    """Translate the SX Function ``f`` into a numpy function of the same inputs and outputs.

    Each input is given as an array whose leading axis runs over the input's nonzeros (omit
    the axis for a scalar input); the trailing shapes must broadcast. Returns a tuple of
    outputs, each ``(nnz, ...)`` or ``(...)`` for scalars. Raises ``NotImplementedError``
    for an operation the translator does not know (e.g. a call to an external function).
    """
    if not f.is_a("SXFunction"):
        f = f.expand()
    # a problem built again from the same model has Functions equal by their serialisation
    key = hashlib.sha256(f.serialize().encode()).digest()
    if key in _TRANSLATIONS:
        return _TRANSLATIONS[key]
    lines = ["def _f(*args):"]
    n_in = f.n_in()
    for i in range(n_in):
        lines.append(f"    x{i} = np.asarray(args[{i}], dtype=float)")
    outs = _translate(
        f, lines, _BINARY, _UNARY, const=repr,
        source=lambda i: f"x{i[0]}" if f.nnz_in(i[0]) == 1 and f.numel_in(i[0]) == 1 else f"x{i[0]}[{i[1]}]",
    )
    ret = []
    for j in range(f.n_out()):
        nnz = f.nnz_out(j)
        items = [outs.get((j, q), "0.0") for q in range(nnz)]
        if f.numel_out(j) == 1:
            ret.append(f"_b({items[0] if items else '0.0'}, _p)")
        else:
            ret.append("np.stack([" + ", ".join(f"_b({it}, _p)" for it in items) + "])")
    lines.append("    _p = _points(args)")
    lines.append("    return (" + ", ".join(ret) + ",)")
    src = "\n".join(lines)
    fn = _compiled_source(src, f.name())

    def evaluate(*args):
        if len(args) != n_in:
            raise TypeError(f"{f.name()} takes {n_in} inputs, got {len(args)}")
        with np.errstate(all="ignore"):
            return fn(*args)

    evaluate.__name__ = f.name()
    evaluate.__doc__ = f"numpy evaluation of the CasADi Function {f.name()!r}:\n{f}"
    evaluate.source = src
    if len(_TRANSLATIONS) >= _SOURCES_KEPT:
        _TRANSLATIONS.pop(next(iter(_TRANSLATIONS)))  # the oldest
    _TRANSLATIONS[key] = evaluate
    return evaluate


#: serialised SX Functions -> their numpy translations, for the process (the translation walks the
#: graph instruction by instruction in Python, ~6x the serialisation's time: 30 vs 5 ms for the P2's
#: Hamiltonian of 2913 instructions)
_TRANSLATIONS: dict = {}
#: generated numpy sources -> their compiled functions, for the process (a problem built again from
#: the same model translates to the same source: its compilation, ~40 % of a translation, is reused)
_SOURCES: dict = {}
_SOURCES_KEPT = 256


def _compiled_source(src: str, name: str):
    """The function ``_f`` that the generated source ``src`` defines, compiled once per process."""
    fn = _SOURCES.get(src)
    if fn is None:
        ns = {"np": np, "_b": _broadcast, "_points": _point_shape, "inf": np.inf, "nan": np.nan}
        with np.errstate(all="ignore"):
            exec(compile(src, f"<numpy_function {name}>", "exec"), ns)  # noqa: S102 - generated from the SX graph
        fn = ns["_f"]
        if len(_SOURCES) >= _SOURCES_KEPT:
            _SOURCES.pop(next(iter(_SOURCES)))  # the oldest
        _SOURCES[src] = fn
    return fn


def array_function(f: ca.Function):
    """``f`` evaluated by numpy (:func:`numpy_function`) with one convention for every input and
    output: an array ``(n_i, points...)``, ``n_i`` the input's (output's) number of nonzeros, also
    for one-element and empty ones (the convention of the general model's Functions).

    >>> x = ca.SX.sym("x"); y = ca.SX.sym("y", 2)
    >>> g = array_function(ca.Function("g", [x, y], [x * y[0], ca.vertcat(x, y[1])]))
    >>> [o.shape for o in g(np.ones((1, 5)), np.ones((2, 5)))]
    [(1, 5), (2, 5)]
    """
    raw = numpy_function(f)
    sizes_in = [f.nnz_in(i) for i in range(f.n_in())]
    scalar_out = [f.numel_out(j) == 1 for j in range(f.n_out())]

    def evaluate(*args):
        conv = []
        for a, n in zip(args, sizes_in):
            a = np.asarray(a, dtype=float)
            if n == 0:
                conv.append(0.0)
            elif n == 1:
                conv.append(a[0] if a.ndim >= 1 and a.shape[0] == 1 else a)
            else:
                conv.append(a)
        return tuple(np.asarray(o, dtype=float)[None] if s else np.asarray(o, dtype=float)
                     for o, s in zip(raw(*conv), scalar_out))

    evaluate.__name__ = f.name()
    return evaluate


def _point_shape(args):
    """The broadcast shape of the points of the inputs ``args`` (of a multi-row input, its trailing
    axes; of one element, its whole shape), once per call; None where they do not broadcast."""
    pts = []
    for a in args:
        s = np.shape(a)
        pts.append(s[1:] if len(s) >= 2 and s[0] > 1 else s)
    try:
        return np.broadcast_shapes(*pts)
    except ValueError:
        return None


def _broadcast(value, points):
    """Give constant outputs the broadcast shape of the (per-point) inputs (``points``:
    :func:`_point_shape`); an output already of that shape is returned as it is."""
    value = np.asarray(value, dtype=float)
    if points is None or value.shape == points:
        return value
    try:
        shape = np.broadcast_shapes(points, value.shape)
    except ValueError:
        return value
    return np.broadcast_to(value, shape).copy() if value.shape != shape else value


def median(values) -> float:
    """``numpy.median`` of the values (flattened), without the import of ``numpy.ma`` that
    ``numpy.median`` makes on first use (10-40 ms of a command-line solve): the middle value, or
    the mean of the two middle ones, as numpy computes them; NaN if any value is NaN or none is
    given.

    >>> median([3.0, 1.0, 2.0]), median([4.0, 1.0, 2.0, 3.0]), median([])
    (2.0, 2.5, nan)
    """
    a = np.sort(np.asarray(values, dtype=float).ravel())
    if a.size == 0 or np.isnan(a[-1]):  # sort puts NaN last
        return float("nan")
    mid = a.size // 2
    return float(a[mid]) if a.size % 2 else float((a[mid - 1] + a[mid]) / 2.0)


def unique_below(values, bound: int):
    """``numpy.unique(values, return_inverse=True)`` for integers in ``[0, bound)``, by marking
    them in a table of ``bound`` flags instead of sorting: ``(unique (U,), inverse of values'
    shape)``, the same arrays (O(n + bound) instead of a sort: the DP's refined positions, ~60,000
    indices below ~3,000 per step, 10x faster). Use it where ``bound`` is of the order of the
    values' count or less.

    >>> u, inv = unique_below([5, 2, 5, 0], 8)
    >>> u.tolist(), inv.tolist()
    ([0, 2, 5], [2, 1, 2, 0])
    """
    v = np.asarray(values, dtype=np.int64)
    mark = np.zeros(int(bound), dtype=np.bool_)
    mark[v.ravel()] = True
    uniq = np.flatnonzero(mark)
    rank = np.cumsum(mark, dtype=np.int64) - 1
    return uniq, rank[v]


GOLDEN = 0.5 * (5.0**0.5 - 1.0)


def golden_section(fun, a, b, iterations):
    """Vectorised golden-section search for minima of ``fun`` on the brackets ``[a, b]``.

    ``fun`` maps an array of points (shape of ``a``) to values. Returns the midpoints of the
    final brackets (width ``0.618**iterations`` of the initial ones).
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    x1 = b - GOLDEN * (b - a)
    x2 = a + GOLDEN * (b - a)
    f1, f2 = fun(x1), fun(x2)
    for _ in range(iterations):
        left = f1 < f2  # the minimum lies in [a, x2]
        a, b = np.where(left, a, x1), np.where(left, x2, b)
        x_new = np.where(left, b - GOLDEN * (b - a), a + GOLDEN * (b - a))
        f_new = fun(x_new)
        x1, x2 = np.where(left, x_new, x2), np.where(left, x1, x_new)
        f1, f2 = np.where(left, f_new, f2), np.where(left, f1, f_new)
    return 0.5 * (a + b)


def illinois(fun, a, b, fa, fb, tol, xtol, budget=80):
    """Root of a scalar function bracketed by ``[a, b]`` (``fa``, ``fb`` of opposite signs):
    Illinois regula falsi. Returns ``(root, evaluations, residual)``: the caller decides whether
    the residual is small enough (a jump in the function stops the bracket, not the residual)."""
    side = 0
    c = 0.5 * (a + b)
    fc = float("inf")
    for n in range(1, budget + 1):
        c = (a * fb - b * fa) / (fb - fa)
        fc = float(fun(c))
        if abs(fc) <= tol or abs(b - a) <= xtol:
            return float(c), n, fc
        if np.sign(fc) == np.sign(fa):
            a, fa = c, fc
            if side == -1:
                fb /= 2
            side = -1
        else:
            b, fb = c, fc
            if side == 1:
                fa /= 2
            side = 1
    return float(c), budget, fc


_SCALAR_BINARY = {
    ca.OP_ADD: "({a} + {b})", ca.OP_SUB: "({a} - {b})", ca.OP_MUL: "({a} * {b})", ca.OP_DIV: "({a} / {b})",
    ca.OP_POW: "({a} ** {b})", ca.OP_CONSTPOW: "({a} ** {b})", ca.OP_FMIN: "min({a}, {b})",
    ca.OP_FMAX: "max({a}, {b})", ca.OP_LT: "(1.0 if {a} < {b} else 0.0)", ca.OP_LE: "(1.0 if {a} <= {b} else 0.0)",
    ca.OP_EQ: "(1.0 if {a} == {b} else 0.0)", ca.OP_NE: "(1.0 if {a} != {b} else 0.0)",
    ca.OP_AND: "(1.0 if ({a} != 0 and {b} != 0) else 0.0)", ca.OP_OR: "(1.0 if ({a} != 0 or {b} != 0) else 0.0)",
    ca.OP_IF_ELSE_ZERO: "({b} if {a} != 0 else 0.0)", ca.OP_ATAN2: "math.atan2({a}, {b})",
    ca.OP_FMOD: "math.fmod({a}, {b})", ca.OP_COPYSIGN: "math.copysign({a}, {b})", ca.OP_HYPOT: "math.hypot({a}, {b})",
}
_SCALAR_UNARY = {
    ca.OP_ASSIGN: "{a}", ca.OP_NEG: "(-{a})", ca.OP_SQ: "({a} * {a})", ca.OP_TWICE: "(2.0 * {a})",
    ca.OP_INV: "(1.0 / {a})", ca.OP_SQRT: "math.sqrt({a}) if {a} >= 0 else math.nan", ca.OP_EXP: "math.exp({a})",
    ca.OP_LOG: "(math.log({a}) if {a} > 0 else math.nan)", ca.OP_SIN: "math.sin({a})", ca.OP_COS: "math.cos({a})",
    ca.OP_TAN: "math.tan({a})", ca.OP_ATAN: "math.atan({a})", ca.OP_SINH: "math.sinh({a})",
    ca.OP_COSH: "math.cosh({a})", ca.OP_TANH: "math.tanh({a})", ca.OP_FABS: "abs({a})",
    ca.OP_FLOOR: "math.floor({a})", ca.OP_CEIL: "math.ceil({a})", ca.OP_NOT: "(1.0 if {a} == 0 else 0.0)",
    ca.OP_SIGN: "(1.0 if {a} > 0 else (-1.0 if {a} < 0 else 0.0))",
}


def scalar_source(f: ca.Function, name: str = "_scalar", scalar_inputs=None) -> str:
    """Straight-line scalar Python source of the SX Function ``f`` (``math`` functions only), for
    compilation (numba). Scalar inputs are arguments ``x{i}``, vector inputs arrays ``x{i}``
    indexed by nonzero; outputs, all scalar, are returned as a tuple. ``scalar_inputs``: the
    indices of the inputs passed as floats (default: those of one element), every other input an
    array even of one element (a kernel generic in the sizes). Raises ``NotImplementedError`` for
    unknown operations or matrix outputs."""
    if not f.is_a("SXFunction"):
        f = f.expand()
    for j in range(f.n_out()):
        if f.nnz_out(j) != 1:
            raise NotImplementedError(f"scalar_source: output {j} of '{f.name()}' is not a scalar")
    args = [f"x{i}" for i in range(f.n_in())]
    lines = [f"def {name}({', '.join(args)}):"]
    scalar = ([f.nnz_in(i) == 1 for i in range(f.n_in())] if scalar_inputs is None
              else [i in set(scalar_inputs) for i in range(f.n_in())])
    outs = _translate(f, lines, _SCALAR_BINARY, _SCALAR_UNARY, const=_scalar_constant,
                      source=lambda i: f"x{i[0]}" if scalar[i[0]] else f"x{i[0]}[{i[1]}]")
    outs = {j: name for (j, _q), name in outs.items()}
    lines.append("    return (" + ", ".join(outs.get(j, "0.0") for j in range(f.n_out())) + ",)")
    return "\n".join(lines)


_COMPILED: dict = {}


def compiled_scalar(f: ca.Function, scalar_inputs=None, inline: bool = False, cache: bool = False):
    """``f`` compiled with numba as a scalar function (see :func:`scalar_source`, whose
    ``scalar_inputs`` this passes on); cached in the process by its generated source (the same
    model compiles once). ``inline``: numba inlines it into its callers (no call, and no
    reference counting of the array arguments: what a small function called in a tight loop
    costs most). ``cache``: the machine code also kept on disk (:func:`_disk_module`), so a
    large function (a model's state-free part: ~1500 operations, tens of seconds of numba) is
    compiled once per machine; not with ``inline``."""
    import math

    from numba import njit

    # a model rebuilt (another load_problem) gives equal Functions: found by their serialisation
    # before the translation (~0.1 s for a model's state-free part) is redone
    if not f.is_a("SXFunction"):
        f = f.expand()
    fkey = (f.serialize(), None if scalar_inputs is None else tuple(scalar_inputs), bool(inline), bool(cache))
    if fkey in _COMPILED:
        return _COMPILED[fkey]
    src = scalar_source(f, scalar_inputs=scalar_inputs)
    key = (src, bool(inline), bool(cache))
    if key in _COMPILED:
        _COMPILED[fkey] = _COMPILED[key]
        return _COMPILED[key]
    if cache and not inline:
        fn = _disk_module(src)
        if fn is not None:
            _COMPILED[key] = _COMPILED[fkey] = fn
            return fn
    ns = {"math": math}
    exec(compile(src, f"<compiled {f.name()}>", "exec"), ns)  # noqa: S102 - generated from the SX graph
    # what a kernel's disk cache keys a captured function by (hevoc._numba_cache.fingerprint)
    ns["_scalar"].__hevoc_source__ = src
    # a name of its own (numba's symbols carry it: generated functions linked into kernels loaded from
    # the disk cache must not share a symbol with another model's)
    import hashlib

    ns["_scalar"].__qualname__ = f"_scalar_{hashlib.sha256(src.encode()).hexdigest()[:16]}"
    opts = {"inline": "always"} if inline else {}
    _COMPILED[key] = _COMPILED[fkey] = fn = njit(cache=False, fastmath=False, **opts)(ns["_scalar"])
    return fn


def _disk_module(src: str, name: str = "_scalar", prefix: str = "hevoc_scalar"):
    """The generated function ``name`` of ``src`` from a module file in the cache folder
    (``hevoc.settings.cache_path``/``generated``, named by the SHA-256 of its text), decorated with
    the healing on-disk cache of :mod:`hevoc._numba_cache`: numba keeps its machine code beside
    it. None where the folder cannot be written, or the file is not this user's alone (it is
    loaded as code)."""
    import hashlib
    import importlib.util
    import os
    import sys

    from . import _atomic
    from .settings import settings

    maker = "compiled_scalar" if name == "_scalar" else "compiled_map"
    text = (f"# generated by hevoc.numeric.{maker} from a CasADi SX Function\nimport math\n\n"
            "from hevoc._numba_cache import njit\n\n\n@njit(cache=True)\n" + src + "\n")
    digest = hashlib.sha256(text.encode()).hexdigest()[:32]
    folder = settings.cache_path / "generated"
    path = folder / f"{prefix}_{digest}.py"
    try:
        if not path.exists():
            folder.mkdir(mode=0o700, parents=True, exist_ok=True)
            _atomic.write_text(path, text)
        st = path.stat()
        if (hasattr(os, "getuid") and st.st_uid != os.getuid()) or st.st_mode & 0o022 or path.read_text() != text:
            return None
        module = f"{prefix}_{digest}"
        if module in sys.modules:
            return getattr(sys.modules[module], name)
        spec = importlib.util.spec_from_file_location(module, path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[module] = mod  # numba's cache finds the function's module by name
        spec.loader.exec_module(mod)
    except OSError:
        return None
    return getattr(mod, name)


# -- four lanes at a time ---------------------------------------------------------------
#
# A model Function evaluated at many points, four at a time in one instruction stream (numba).
#
# The SOE increment of an RK4 arc is a chain of some thirty square roots and divisions, each
# waiting for the one before: one evaluation at a time leaves the floating-point units idle most
# of the time (about 0.5 us per arc on the truck's ultracapacitor). :func:`compiled_map` writes the
# Function's straight-line source (:func:`scalar_source`) once per lane, the lanes'
# statements interleaved, so four independent chains run side by side (and LLVM may pack them
# into vector instructions): each lane performs exactly the operations of the scalar function in
# its order (no reassociation, no fused multiply-add: numba's default, ``fastmath=False``), so the
# floats are those of :func:`compiled_scalar`, at about a third of the time.

#: points per group (eight lanes compile for minutes and are no faster on a 16-register machine)
LANES = 4

_MAPS: dict = {}


def lanes_source(f, outputs, scalar_inputs=None, name: str = "_map") -> str:
    """Python source of ``name(X, *arrays, O, n)``: the outputs ``outputs`` (indices) of the SX
    Function ``f`` at the ``n`` points of ``X`` into the rows of ``O``.

    ``X``: one row per scalar input of ``f`` (``scalar_inputs``, indices; default: the inputs of
    one element, as :func:`scalar_source` takes them), one column per point;
    ``arrays``: its other inputs, shared by every point, in their order; ``O[q, p]``: output
    ``outputs[q]`` at point ``p``. The points go in groups of :data:`LANES`; the last group
    repeats the last point in its unused lanes (the same floats written twice).
    """
    if not f.is_a("SXFunction"):
        f = f.expand()
    scalar = ([f.nnz_in(i) == 1 for i in range(f.n_in())] if scalar_inputs is None
              else [i in set(scalar_inputs) for i in range(f.n_in())])
    src = scalar_source(f, scalar_inputs=[i for i in range(f.n_in()) if scalar[i]]).splitlines()
    body, ret = src[1:-1], src[-1]
    arrays = [f"x{i}" for i in range(f.n_in()) if not scalar[i]]
    names = re.findall(r"o\d+_0", ret)
    if any(not 0 <= q < len(names) for q in outputs):
        raise ValueError(f"lanes_source: outputs {list(outputs)} of '{f.name()}', which has {len(names)}")
    # the per-lane names: the work variables, the outputs, the scalar inputs (not an array's x5[3])
    scalar_in = "|".join(f"x{i}" for i in range(f.n_in()) if scalar[i]) or "(?!)"
    pattern = re.compile(rf"\b(w\d+|o\d+_0|(?:{scalar_in})(?!\s*\[))\b")
    lines = [f"def {name}(X, {''.join(a + ', ' for a in arrays)}O, n):",
             f"    for s in range(0, n, {LANES}):"]
    for lane in range(LANES):
        lines.append(f"        p{lane} = min(s + {lane}, n - 1)")
    row = 0
    for i in range(f.n_in()):
        if scalar[i]:
            lines += [f"        x{i}_{lane} = X[{row}, p{lane}]" for lane in range(LANES)]
            row += 1
    for line in body:
        for lane in range(LANES):
            lines.append("    " + pattern.sub(lambda m: f"{m.group(1)}_{lane}", line))
    for q, j in enumerate(outputs):
        lines += [f"        O[{q}, p{lane}] = {names[j]}_{lane}" for lane in range(LANES)]
    return "\n".join(lines)


def compiled_map(f, outputs=(0,), scalar_inputs=None, cache: bool = False):
    """:func:`lanes_source` of ``f`` compiled with numba (once per process and Function): a
    function ``(X, *arrays, O, n)`` for the kernels to call (not inlined: one compilation, ~1 us
    of work per call of four points against a call's few nanoseconds). ``cache``: the machine code
    also kept on disk, as :func:`compiled_scalar` keeps it (a model's RK4 arc in four lanes
    compiles for tens of seconds: once per machine).

    Examples
    --------
    >>> import casadi as ca, numpy as np
    >>> x, y = ca.SX.sym("x"), ca.SX.sym("y")
    >>> fm = compiled_map(ca.Function("f", [x, y], [ca.sqrt(x) * y, x + y]), outputs=(1, 0))
    >>> X = np.array([[4.0, 9.0, 16.0, 25.0, 36.0], [1.0, 2.0, 3.0, 4.0, 5.0]])
    >>> O = np.empty((2, 5))
    >>> fm(X, O, 5)
    >>> O.tolist()
    [[5.0, 11.0, 19.0, 29.0, 41.0], [2.0, 6.0, 12.0, 20.0, 30.0]]
    """
    from numba import njit

    if not f.is_a("SXFunction"):
        f = f.expand()
    key = (f.serialize(), tuple(outputs), None if scalar_inputs is None else tuple(scalar_inputs), bool(cache))
    if key not in _MAPS:
        src = lanes_source(f, tuple(outputs), scalar_inputs)
        fn = _disk_module(src, name="_map", prefix="hevoc_lanes") if cache else None
        if fn is None:
            import math

            digest = hashlib.sha256(src.encode()).hexdigest()[:16]
            ns = {"math": math}
            exec(compile(src, f"<lanes {f.name()}>", "exec"), ns)  # noqa: S102 - generated from the SX graph
            fn = ns["_map"]
            fn.__hevoc_source__ = src  # what a kernel's disk cache keys a captured function by
            fn.__qualname__ = f"_map_{digest}"  # a symbol of its own (see compiled_scalar)
            fn = njit(cache=False, fastmath=False)(fn)
        _MAPS[key] = fn
    return _MAPS[key]
