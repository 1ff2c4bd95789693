"""A model Function evaluated at many points, four at a time in one instruction stream (numba).

The SOE increment of an RK4 arc is a chain of some thirty square roots and divisions, each
waiting for the one before: one evaluation at a time leaves the floating-point units idle most
of the time (about 0.5 us per arc on the truck's ultracapacitor). :func:`compiled_map` writes the
Function's straight-line source (:func:`hevoc.numeric.scalar_source`) once per lane, the lanes'
statements interleaved, so four independent chains run side by side (and LLVM may pack them
into vector instructions): each lane performs exactly the operations of the scalar function in
its order (no reassociation, no fused multiply-add: numba's default, ``fastmath=False``), so the
floats are those of :func:`hevoc.numeric.compiled_scalar`, at about a third of the time.
"""

from __future__ import annotations

import hashlib
import math
import re

__all__ = ["LANES", "lanes_source", "compiled_map"]

#: points per group (eight lanes compile for minutes and are no faster on a 16-register machine)
LANES = 4

_CACHE: dict = {}


def lanes_source(f, outputs, scalar_inputs=None, name: str = "_map") -> str:
    """Python source of ``name(X, *arrays, O, n)``: the outputs ``outputs`` (indices) of the SX
    Function ``f`` at the ``n`` points of ``X`` into the rows of ``O``.

    ``X``: one row per scalar input of ``f`` (``scalar_inputs``, indices; default: the inputs of
    one element, as :func:`hevoc.numeric.scalar_source` takes them), one column per point;
    ``arrays``: its other inputs, shared by every point, in their order; ``O[q, p]``: output
    ``outputs[q]`` at point ``p``. The points go in groups of :data:`LANES`; the last group
    repeats the last point in its unused lanes (the same floats written twice).
    """
    from ..numeric import scalar_source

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


def compiled_map(f, outputs=(0,), scalar_inputs=None):
    """:func:`lanes_source` of ``f`` compiled with numba (once per process and Function): a
    function ``(X, *arrays, O, n)`` for the kernels to call (not inlined: one compilation, ~1 us
    of work per call of four points against a call's few nanoseconds).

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
    key = (f.serialize(), tuple(outputs), None if scalar_inputs is None else tuple(scalar_inputs))
    if key not in _CACHE:
        src = lanes_source(f, tuple(outputs), scalar_inputs)
        digest = hashlib.sha256(src.encode()).hexdigest()[:16]
        ns = {"math": math}
        exec(compile(src, f"<lanes {f.name()}>", "exec"), ns)  # noqa: S102 - generated from the SX graph
        fn = ns["_map"]
        fn.__hevoc_source__ = src  # what a kernel's disk cache keys a captured function by
        fn.__qualname__ = f"_map_{digest}"  # a symbol of its own (see hevoc.numeric.compiled_scalar)
        _CACHE[key] = njit(cache=False, fastmath=False)(fn)
    return _CACHE[key]
