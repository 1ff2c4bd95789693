"""The NLP of a nodal transcription (trapezoidal, rk4) with its derivatives from per-interval kernels.

Every mesh interval ``j`` of a nodal transcription couples four local quantities,
``a_j = (x_j, x_{j+1}, u_j, bus_j)`` (SOE at its two nodes, storage power in kW, bus power
in kW including the friction-brake variable of a braking step; a braking step's storage power is
``bus - g`` when the NLP's variable there is the genset power ``g``), and contributes

- the defect row ``D (x_{j+1} - x_j - increment_j)``,
- the running cost ``cost_j / J_scale``,
- the path rows of the SOE-dependent storage limits.

SX Functions of one interval hold all the NLP needs: the values (the rows, and the cost apart,
since Ipopt evaluates the objective and the rows at different calls), their first derivatives
in ``a_j`` (the structural nonzeros of the constraint Jacobian and the cost gradient), and the
upper triangle of the Hessian of ``sigma cost_j / J_scale + nu^T rows_j`` in ``a_j``. They are
mapped over the mesh and their nonzeros scattered (and summed, where neighbouring intervals share
a node) into the global gradient, Jacobian and Hessian by constant sparse matrices; Ipopt
receives these as ``grad_f``, ``jac_g`` and ``hess_lag``. This is the same NLP CasADi derives from
the mapped interval Function (the tests compare both), without the generic sweeps of its
algorithmic differentiation over the whole mesh; with a C compiler on the machine the kernels are
compiled (:mod:`hevoc._ccompile`; the compiled value kernels carry first derivatives only, which
is all CasADi's Ipopt interface asks of them once the three derivative Functions are given).
"""

from __future__ import annotations

import hashlib

import casadi as ca
import numpy as np

from .._ccompile import compile_functions
from ..settings import settings
from .rows import KW, genset_rows

__all__ = ["nodal_nlp", "CHUNK", "HESSIAN_OF_LAST_VARIANT"]


#: intervals per call of a compiled kernel (the library holds each kernel mapped over this many):
#: one call per interval cost ~0.15 us apart from the work, 3-7 ms per kernel and NLP evaluation
#: on the truck's 31,200-step shift (its cost kernel 3.6 -> 0.6 ms, the rows 20 -> 15 ms). The calls
#: run serially: CasADi's "thread" map over two threads (a std::thread per share, per evaluation) made
#: the shift no faster and beside a busy process much slower (fresh-process pairs, 2 cores shared with
#: other sessions: medians of 3-4 runs 5.32 / 5.59 s wall with 1 / 2 threads at a load of ~2-3,
#: 4.40 / 5.03 s at ~1.3-2, beside one more CPU-bound process 9.8 / 13.5 s; the same optimum to the
#: bit): a share whose thread waits for a core holds up the evaluation,
#: and Linux's per-session scheduling groups (autogroup) give a process no more CPU beside other
#: sessions' work however many threads it starts
CHUNK = 64

#: whether an NLP with variants (:func:`nodal_nlp`) takes the last variant's Hessian at every ``p``:
#: the rk4 presolve's twin (1 substep) is the last, and the 4-substep solve that starts from its
#: optimum takes one Newton step, whose convergence does not need the exact Hessian (the gradient and
#: the Jacobian, which decide the optimum, stay exact). The truck's shift: the same 30 + 1 iterations
#: and optimum (68190.46073487 g, 1e-13 relative), Ipopt's function evaluations 1.54 -> 1.49 s CPU
#: (the 4-substep Hessian kernel has 2,277 instructions, the twin's 567), medians of 3 at a load of ~4
HESSIAN_OF_LAST_VARIANT = True


def _kernels(f_int, n_data):
    """The per-interval SX Functions and the sparsity of their derivative outputs.

    ``data = (t, h, D, 1 / J_scale, exo...)`` per interval: the scalings are inputs, so one
    compiled kernel serves every horizon of a model.
    """
    xl, xr, u, bkw = (ca.SX.sym(k) for k in ("xl", "xr", "u_kW", "bus_kW"))
    a = ca.vertcat(xl, xr, u, bkw)
    d = ca.SX.sym("data", n_data)
    inc, cost, path = f_int(xl, xr, u, KW * bkw, d[0], d[1], d[4:])
    rows = ca.vertcat(d[2] * (xr - xl - inc), path)
    fc = cost * d[3]
    m = int(path.numel())
    # the rows and the cost in Functions of their own: Ipopt evaluates the objective and the rows
    # apart, and the cost alone does not read the dynamics when the running cost does not depend on the
    # SOE (the EcoCAR's and the truck's fuel): the truck's shift spent as long in the objective as in
    # the rows, RK4 included, before
    kval = ca.Function("hevoc_kval", [a, d], [rows])
    kcost = ca.Function("hevoc_kcost", [a, d], [fc])
    jac = ca.jacobian(rows, a)
    grad = ca.densify(ca.gradient(fc, a))
    # the derivative kernels also return the values they differentiate (shared subexpressions):
    # Ipopt's Jacobian and gradient callbacks return g and f with them
    kjac = ca.Function("hevoc_kjac", [a, d], [ca.vertcat(rows, *jac.nonzeros())])
    kgrad = ca.Function("hevoc_kgrad", [a, d], [ca.vertcat(fc, grad)])
    lam = ca.SX.sym("lam", 1 + m)
    sigma = ca.SX.sym("sigma")
    hess = ca.triu(ca.hessian(sigma * fc + ca.dot(lam, rows), a)[0])
    khess = ca.Function("hevoc_khess", [a, d, lam, sigma], [ca.vertcat(*hess.nonzeros())])
    jr, jc = jac.sparsity().get_triplet()
    hr, hc = hess.sparsity().get_triplet()
    return (kval, kjac, kgrad, khess, kcost), m, (np.array(jr, int), np.array(jc, int)), (np.array(hr, int), np.array(hc, int))


#: the compiled kernel sets loaded in this process (:func:`_compiled`), by a digest of the SX kernels
_COMPILED: dict = {}


def _compiled(kernels):
    """``(compiled kernels, how)``: the SX kernels of :func:`_kernels` mapped over :data:`CHUNK`
    intervals and compiled (:func:`hevoc._ccompile.compile_functions`), or the reason they are not.
    A set loaded before in this process is looked up by the digest of its serialization (~9 ms
    for the truck's) instead of generating its C code again to find its library (~60 ms per set:
    the truck's shift solve after one on another cycle of the model, whose kernels are the same);
    while compiling is on (``hevoc.settings.compiling``)."""
    if not settings.compiling:
        return compile_functions(kernels, "nlp_kernel")  # the originals, with the reason
    digest = hashlib.sha256("\0".join(k.serialize() for k in kernels).encode()).hexdigest()
    key = (digest, CHUNK)
    if key not in _COMPILED:
        chunked = [k.map(f"{k.name()}_x{CHUNK}", "serial", CHUNK, [], []) for k in kernels]
        loaded, how = compile_functions(chunked, "nlp_kernel", with_jacobian=(0, 4))
        if how != "compiled":
            return loaded, how
        _COMPILED[key] = loaded
    return _COMPILED[key], "compiled"


#: the last scatter patterns built (:func:`_scatter`), by a digest of their arguments: a solve
#: built again (a repeated solve, the lazy path rows' next round, the rk4 presolve's own NLP where
#: its patterns differ from the solve's) finds them (0.25 s of the 0.85-s build of the truck's
#: shift NLP)
_SCATTERS: dict = {}
_SCATTERS_KEPT = 4


def _scatter(rows, cols, src, n_src, shape, weights):
    """Sparsity of the (row, col) pattern and the sparse DM summing weighted sources into its nonzeros.

    Entry ``i`` of the source vector, times ``weights[i]``, lands at ``(rows[i], cols[i])``;
    duplicates are summed. Returns the global Sparsity (column-major nonzeros) and the (nnz x n_src)
    DM; the last :data:`_SCATTERS_KEPT` patterns are kept (the DM is constant: a caller must not
    modify it).
    """
    digest = hashlib.sha1()
    for a in (rows, cols, src):
        digest.update(np.ascontiguousarray(a, dtype=np.int64).tobytes())
    digest.update(np.ascontiguousarray(weights, dtype=float).tobytes())
    key = (digest.hexdigest(), int(n_src), tuple(int(n) for n in shape))
    if key not in _SCATTERS:
        while len(_SCATTERS) >= _SCATTERS_KEPT:
            _SCATTERS.pop(next(iter(_SCATTERS)))
        _SCATTERS[key] = _build_scatter(rows, cols, src, n_src, shape, weights)
    return _SCATTERS[key]


def _build_scatter(rows, cols, src, n_src, shape, weights):
    """:func:`_scatter`, built."""
    key = cols.astype(np.int64) * shape[0] + rows
    uniq, pos = np.unique(key, return_inverse=True)
    r_u, c_u = uniq % shape[0], uniq // shape[0]
    colind = np.searchsorted(c_u, np.arange(shape[1] + 1))
    sp = ca.Sparsity(int(shape[0]), int(shape[1]), colind.tolist(), r_u.tolist())
    M = ca.DM.triplet(pos.tolist(), src.tolist(), _entries(weights), int(uniq.size), int(n_src))
    return sp, M


def _entries(weights):
    """The DM of a triplet matrix's entries ``weights`` (CasADi's ones where all are 1)."""
    weights = np.asarray(weights, dtype=float)
    return ca.DM.ones(weights.size) if np.all(weights == 1.0) else ca.DM(weights.tolist())


#: the last constant matrices made (:func:`_constant`), by a digest of their values: a solve built
#: again on the same intervals (as above) finds them
_CONSTANTS: dict = {}
_CONSTANTS_KEPT = 2


def _constant(values: np.ndarray) -> ca.DM:
    """``ca.DM(values)``, the last :data:`_CONSTANTS_KEPT` kept (CasADi converts ~0.3 us per element:
    0.1 s for the truck's 31,200-step shift's 13 x 31,232 interval data); a caller must not modify it."""
    values = np.ascontiguousarray(values, dtype=float)
    key = (hashlib.sha1(values.tobytes()).hexdigest(), values.shape)
    if key not in _CONSTANTS:
        while len(_CONSTANTS) >= _CONSTANTS_KEPT:
            _CONSTANTS.pop(next(iter(_CONSTANTS)))
        _CONSTANTS[key] = ca.DM(values)
    return _CONSTANTS[key]


def _same_structure(sets) -> bool:
    """Whether the kernel sets of :func:`_kernels` have the same path rows and derivative patterns
    (then one NLP can switch between them)."""
    _, m, (jr, jc), (hr, hc) = sets[0]
    return all(s[1] == m and all(np.array_equal(a, b) for a, b in zip(s[2] + s[3], (jr, jc, hr, hc)))
               for s in sets[1:])


def _switched(kernels):
    """One kernel of each set, as one Function whose first input (a scalar) picks the set: 0 the
    first, ``i`` the ``i``-th (CasADi's conditional: only the picked kernel runs); the kernel
    itself when there is one set."""
    if len(kernels) == 1:
        return kernels[0]
    return ca.Function.conditional(f"{kernels[0].name()}_switch", list(kernels[:-1]), kernels[-1])


def _kernel_inputs(w, ns, N, sub, brake_of, bus_kW, genset, S_pad):
    """The kernels' input ``a_j = (x_j, x_{j+1}, u_j, bus_j)`` of every interval, a 4 x ``S_pad``
    MX of the NLP variables ``w`` (``ns`` nodes, ``N`` steps, then the braking steps' variables):
    ``sub`` the step of each of the S intervals, ``brake_of`` its braking step's position among
    them (-1: none), ``bus_kW`` its bus power without the brake; with ``genset`` a braking step's
    ``u`` is ``bus - g`` (``g`` its NLP variable). The columns past S copy the last interval's.

    One index into one vector: ``w``, then the bus power ``P + b`` and the storage power ``-g + bus``
    of the braking intervals, then the bus powers of the others (the values to the bit of the
    slices, transposes, sparse product for the brake, scalings for the genset's ``u``, vertcat and
    padding it replaces). Each of the five NLP Functions gathers it once (CasADi evaluates each on
    its own: they cannot share it): 0.5 ms an evaluation before, 0.2 ms this way on the truck's
    31,200-step shift (the minimum of 200 calls of a Function summing it, less one summing ``w``);
    in the NLP's Functions at the presolve's ``p`` (minima of 40 interleaved calls) f 1.3-1.4 ->
    0.9 ms, g 5.0 -> 4.2, grad_f 3.0-3.2 -> 2.3, jac_g 10.3-10.7 -> 9.5-9.8, hess_lag 17.3-18.2 ->
    16.8-17.1 ms: ~3.5 ms an iteration, ~0.1 s a solve.
    """
    S, nv = sub.size, int(w.numel())
    on = np.flatnonzero(brake_of >= 0)
    parts = [w]
    if on.size:
        bus_on = ca.DM(bus_kW[on]) + w[(ns + N + brake_of[on]).tolist()]
        parts.append(bus_on)
        if genset:  # the storage power of a braking step, bus - g
            parts.append(-w[(ns + sub[on]).tolist()] + bus_on)
    off_u = nv + on.size
    off_bus = off_u + (on.size if genset else 0)
    parts.append(ca.DM(np.asarray(bus_kW, dtype=float)))
    jj = np.minimum(np.arange(S_pad), S - 1)  # the padding copies the last interval
    pos = np.full(S, -1, dtype=np.int64)
    pos[on] = np.arange(on.size)
    k = pos[jj]
    idx = np.empty((S_pad, 4), dtype=np.int64)  # column-major over the 4 x S_pad input
    idx[:, 0], idx[:, 1] = jj, jj + 1
    idx[:, 2] = np.where(k >= 0, off_u + k, ns + sub[jj]) if genset else ns + sub[jj]
    idx[:, 3] = np.where(k >= 0, nv + k, off_bus + jj)
    return ca.reshape(ca.vertcat(*parts)[idx.ravel().tolist()], 4, S_pad)


def nodal_nlp(tr, f_int, objective_scale, compile_kernels: bool | None = None, variants=()):
    """``(nlp, nlpsol options, how, number of path rows, which path rows are kept)`` for the
    nodal transcription ``tr`` (one step per interval or finer, not coarser) with interval
    Function ``f_int``.

    The variables and constraint rows are ordered as in
    :meth:`hevoc.collocation.base.Transcription.build`: ``x`` (SOE at the mesh nodes), ``u`` (kW
    per step), ``b`` (kW per braking step); defects, genset rows of the braking steps, path rows
    interval by interval. With ``tr.genset_variables``
    (:func:`~hevoc.collocation.rows.genset_variables_hold`) the ``u`` of a braking step is its genset
    power ``g`` (kW), the kernels see the storage power ``bus - g``, and there are no genset rows
    (the kernels' derivatives in ``u`` reach the columns of ``g`` and ``b`` by the chain rule of the
    scatter: ``T' H T`` for the Hessian). ``how`` says how the kernels run.

    ``variants``: further interval Functions of the same NLP (the same path rows and derivative
    patterns as ``f_int``'s, e.g. fewer RK4 substeps): the NLP then has a parameter ``p`` (one
    value) that picks the interval Function, 0 ``f_int``, ``i`` the ``i``-th variant, so one NLP
    (one graph, one set of scatter patterns) serves them all (the Hessian is the last variant's at
    every ``p``: :data:`HESSIAN_OF_LAST_VARIANT`); the variants are dropped (``p`` has no value)
    when their patterns differ from ``f_int``'s.

    Examples
    --------
    >>> import hevoc
    >>> from hevoc.collocation.transcriptions import make_transcription
    >>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    >>> tr = make_transcription(p, "trapezoidal")
    >>> nlp, opts, how, n_path, kept = nodal_nlp(tr, tr.interval_function(), 0.1)
    >>> sorted(opts), how, n_path, nlp["g"].numel() == tr.S + p.brake_steps.size
    (['grad_f', 'hess_lag', 'jac_g'], 'virtual machine: small mesh', 0, True)
    """
    p = tr.p
    N, S, ns = p.n_steps, tr.S, tr.ns
    kb = p.brake_steps
    nb = kb.size
    nv = ns + N + nb
    # the genset power as the variable of each braking step (u = bus - g): no genset rows
    genset = bool(tr.genset_variables and nb)
    n_gen = 0 if genset else nb
    sub = np.asarray(tr.mesh.sub_step, dtype=np.int64)
    exo = p.exogenous()[:, sub]
    data = np.vstack([tr.mesh.sub_t, tr.mesh.sub_h, np.full(S, tr.D), np.full(S, 1.0 / objective_scale), exo])
    sets = [_kernels(f, data.shape[0]) for f in (f_int, *variants)]
    if not _same_structure(sets):
        sets = sets[:1]
    kernel_sets = [k for k, *_ in sets]
    _, m, (jr, jc), (hr, hc) = sets[0]
    if compile_kernels is None:
        work = S * sum(k.n_instructions() for k in kernel_sets[0])
        compile_kernels = S >= settings.compile_from_intervals or work >= settings.compile_from_work
    how = "virtual machine: small mesh"
    chunk = 1
    if compile_kernels:
        compiled = []
        for ks in kernel_sets:  # one library per set (the same as without variants: cached alike)
            loaded, how = _compiled(ks)
            if how != "compiled":
                break
            compiled.append(loaded)
        else:
            kernel_sets, chunk = compiled, CHUNK
    kval, kjac, kgrad, khess, kcost = (_switched(ks) for ks in zip(*kernel_sets))
    par = ca.MX.sym("p", 1 if len(kernel_sets) > 1 else 0)
    selector = (par,) if len(kernel_sets) > 1 else ()  # the switch's first input
    hess_selector = selector
    if len(kernel_sets) > 1 and HESSIAN_OF_LAST_VARIANT:
        khess, hess_selector = kernel_sets[-1][3], ()
    S_pad = -(-S // chunk) * chunk

    def padded(a):
        """A 1 x S or rows x S argument padded to ``S_pad`` columns with copies of the last interval."""
        return ca.horzcat(a, ca.repmat(a[:, -1], 1, S_pad - S)) if S_pad > S else a

    def mapped(kernel, *args, selector=selector):
        """``kernel`` over the S intervals (1 x S_pad or rows x S_pad arguments, :func:`padded`,
        scalars broadcast), in calls of ``chunk`` intervals, the padding's results dropped."""
        out = kernel.map(S_pad // chunk)(*selector, *args)
        # horzsplit, not out[:, :S]: CasADi's slice builds an index per element (14 ms per kernel on
        # the truck's 31,200-step shift, 1.4 ms this way)
        return ca.horzsplit(out, [0, S, S_pad])[0] if S_pad > S else out
    # path rows: with the limits binding at the step ends (charge row at the start, discharge row
    # at the end), a row is redundant where the step's own power bound is already tighter than the
    # storage limit at its tightest (zeta_min) -- it holds for every SOE in the bounds; dropped
    keep = np.ones((m, S), dtype=bool)
    if m == 2 and tr.ends_bind:
        lo_min, hi_min = (float(v) for v in p.functions()["power_bounds"](p.zeta_min))
        lo_W, hi_W = tr.storage_bounds_W()
        keep[0] = lo_W[sub] < lo_min
        keep[1] = hi_W[sub] > hi_min
    if tr.row_mask is not None:  # the rows the transcription holds (the others added if violated)
        keep &= tr.row_mask
    flat = keep.T.ravel()  # interval by interval, as the rows are ordered
    n_path = int(flat.sum())
    path_row = np.full(m * S, -1, dtype=np.int64)
    path_row[flat] = S + n_gen + np.arange(n_path)
    path_row = path_row.reshape(S, m).T  # (m, S)
    ng = S + n_gen + n_path

    # the global columns of each local input of each interval, with the input's derivative in them:
    # two maps (column -1: none; the bus of a non-braking step has none), the second one only for
    # the storage power of a braking step with the genset variable, u = bus - g: d u / d g = -1 in
    # the first map, d u / d b = +1 in the second
    brake_pos = np.full(N, -1, dtype=np.int64)
    brake_pos[kb] = np.arange(nb)
    j = np.arange(S)
    bcol = np.where(brake_pos[sub] >= 0, ns + N + brake_pos[sub], -1)
    colmap = np.vstack([j, j + 1, ns + sub, bcol])  # (4, S)
    weight = np.ones((4, S))
    colmap2, weight2 = np.full((4, S), -1, dtype=np.int64), np.zeros((4, S))
    braking = bcol >= 0
    if genset:
        weight[2, braking] = -1.0
        colmap2[2, braking] = bcol[braking]
        weight2[2, braking] = 1.0
    maps = ((colmap, weight), (colmap2, weight2))

    w = ca.MX.sym("w", nv)
    X, U, B = w[:ns], w[ns:ns + N], w[ns + N:]
    A = _kernel_inputs(w, ns, N, sub, brake_pos[sub], p.P_bus_W[sub] / KW, genset, S_pad)
    D_ = _constant(np.hstack([data, np.repeat(data[:, -1:], S_pad - S, axis=1)]))

    zf = ca.SX.sym("zeta_f")
    phi = p.functions()["terminal"](zf) / objective_scale
    dphi = ca.gradient(phi, zf)
    terminal = ca.Function("terminal_scaled", [zf], [phi, dphi, ca.gradient(dphi, zf)])
    phi_x, dphi_x, d2phi_x = terminal(X[-1])

    val = mapped(kval, A, D_)
    f = ca.sum2(mapped(kcost, A, D_)) + phi_x
    gen = genset_rows(p, U, B) if n_gen else ca.MX(0, 1)
    g = ca.vertcat(val[0, :].T, gen, ca.reshape(val[1:1 + m, :], m * S, 1)[np.flatnonzero(flat).tolist()])

    # Jacobian: the kernel's nonzeros, column-major over its nJ x S output (after the 1 + m rows)
    nJ = jr.size
    jout = mapped(kjac, A, D_)
    Jv = ca.reshape(jout[1 + m:, :], nJ * S, 1)
    g_j = ca.vertcat(jout[0, :].T, gen, ca.reshape(jout[1:1 + m, :], m * S, 1)[np.flatnonzero(flat).tolist()])
    src = (j[None, :] * nJ + np.arange(nJ)[:, None]).ravel()
    path_of = path_row[np.maximum(jr - 1, 0)] if m else np.zeros((nJ, S), np.int64)
    grow = np.where(jr[:, None] == 0, j[None, :], path_of).ravel()
    rows_, cols_, srcs_, weights_ = [], [], [], []
    for cmap, wmap in maps:
        gcol = cmap[jc].ravel()
        keep = (gcol >= 0) & (grow >= 0)
        rows_.append(grow[keep])
        cols_.append(gcol[keep])
        srcs_.append(src[keep])
        weights_.append(wmap[jc].ravel()[keep])
    if n_gen:  # genset rows of the braking steps: d/du = -1, d/db = +1 (constants after the kernel's)
        q = np.arange(nb)
        rows_ += [S + q, S + q]
        cols_ += [ns + kb, ns + N + q]
        srcs_ += [nJ * S + q, nJ * S + nb + q]
        weights_ += [np.ones(nb), np.ones(nb)]
    sp_j, M_j = _scatter(np.concatenate(rows_), np.concatenate(cols_), np.concatenate(srcs_),
                         nJ * S + 2 * n_gen, (ng, nv), np.concatenate(weights_))
    consts = ca.DM(np.concatenate([-np.ones(n_gen), np.ones(n_gen)]))
    jac_g = ca.MX(sp_j, ca.mtimes(M_j, ca.vertcat(Jv, consts)))

    # gradient of the objective: the kernel's four entries per interval, summed at shared nodes
    gout = mapped(kgrad, A, D_)
    f_g = ca.sum2(gout[0, :]) + phi_x
    Gv = ca.reshape(gout[1:, :], 4 * S, 1)
    gsrc = (j[None, :] * 4 + np.arange(4)[:, None]).ravel()
    gv, gs, gw = [], [], []
    for cmap, wmap in maps:
        gidx = cmap.ravel()
        keep = gidx >= 0
        gv.append(gidx[keep])
        gs.append(gsrc[keep])
        gw.append(wmap.ravel()[keep])
    gv = np.concatenate(gv + [[ns - 1]])
    gs = np.concatenate(gs + [[4 * S]])
    gw = np.concatenate(gw + [[1.0]])
    Mg = ca.DM.triplet(gv.tolist(), gs.tolist(), _entries(gw), nv, 4 * S + 1)
    grad_f = ca.densify(ca.mtimes(Mg, ca.vertcat(Gv, dphi_x)))

    # Hessian of the Lagrangian: the kernel's upper triangle, summed where intervals share a node
    lam_f = ca.MX.sym("lam_f")
    lam_g = ca.MX.sym("lam_g", ng)
    lam_rows = lam_g[:S].T
    if m:  # the multipliers of the path rows, zero for the dropped ones (a product with the n_path
        # entries of a selection, not an index of all m x S entries: 11 -> ~1 ms on the truck's shift)
        held = np.flatnonzero(path_row.T.ravel() >= 0)
        pick_rows = ca.DM.triplet(held.tolist(), path_row.T.ravel()[held].tolist(), ca.DM.ones(held.size), m * S, ng)
        lam_rows = ca.vertcat(lam_rows, ca.reshape(ca.densify(ca.mtimes(pick_rows, lam_g)), m, S))
    lam_rows = padded(lam_rows)
    nH = hr.size
    Hv = ca.reshape(mapped(khess, A, D_, lam_rows, lam_f, selector=hess_selector), nH * S, 1)
    hsrc = (j[None, :] * nH + np.arange(nH)[:, None]).ravel()
    # the upper triangle of T' H T (T: the maps' weighted columns): the kernel's entry (r, c), r <= c,
    # lands at each pair of a column of r and one of c, ordered into the upper triangle; twice on the
    # diagonal when r < c meet in one column; for r = c each unordered pair of its columns once
    same = np.repeat(hr == hc, S)
    hrows, hcols, hsrcs, hweights = [], [], [], []
    for ia, (ma, wa) in enumerate(maps):
        for ib, (mb, wb) in enumerate(maps):
            pr, pc = ma[hr].ravel(), mb[hc].ravel()
            keep = (pr >= 0) & (pc >= 0)
            if ib < ia:
                keep &= ~same
            times = wa[hr].ravel() * wb[hc].ravel() * np.where(~same & (pr == pc), 2.0, 1.0)
            hrows.append(np.minimum(pr, pc)[keep])
            hcols.append(np.maximum(pr, pc)[keep])
            hsrcs.append(hsrc[keep])
            hweights.append(times[keep])
    sp_h, M_h = _scatter(np.concatenate(hrows + [[ns - 1]]), np.concatenate(hcols + [[ns - 1]]),
                         np.concatenate(hsrcs + [[nH * S]]), nH * S + 1, (nv, nv),
                         np.concatenate(hweights + [[1.0]]))
    hess = ca.MX(sp_h, ca.mtimes(M_h, ca.vertcat(Hv, lam_f * d2phi_x)))

    nlp = {"x": w, "p": par, "f": f, "g": g}
    opts = {
        "grad_f": ca.Function("nlp_grad_f", [w, par], [f_g, grad_f]),
        "jac_g": ca.Function("nlp_jac_g", [w, par], [g_j, jac_g]),
        "hess_lag": ca.Function("nlp_hess_l", [w, par, lam_f, lam_g], [hess]),
    }
    return nlp, opts, how, n_path, flat
