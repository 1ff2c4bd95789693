"""The C step of the causal rollouts (hevoc._causal_loops) chooses as numpy does: the ECMS sweep's
table, ECMS and i-ECMS (with and without the penalty) are the same to the bit with and without it; a strategy with no admissible
candidate leaves the step to numpy (its least-violation fallback)."""

import numpy as np
import pandas as pd
import pytest

import hevoc
import hevoc._ccompile as cc
from hevoc import _causal_loops
from hevoc.ecms import ecms_sweep

pytestmark = pytest.mark.skipif(cc._compiler() is None, reason="no C compiler on the PATH")


def test_sweep_and_ecms_are_numpys_to_the_bit(monkeypatch):
    p = hevoc.load_problem("ecocar_phev", cycle="us06", mode="cs")
    grid = np.round(np.arange(2.4, 3.01, 0.2), 3)
    fast, best_fast = ecms_sweep(p, grid, grid)
    sols_fast = [hevoc.solve(p, method=m) for m in ("ecms", "iecms")]
    sols_fast.append(hevoc.solve(p, method="iecms", penalty_on=True))
    with monkeypatch.context() as m:
        m.setattr(_causal_loops, "choose", lambda *a, **k: None)
        ref, best_ref = ecms_sweep(p, grid, grid)
        sols_ref = [hevoc.solve(p, method=m) for m in ("ecms", "iecms")]
        sols_ref.append(hevoc.solve(p, method="iecms", penalty_on=True))
    pd.testing.assert_frame_equal(fast, ref, check_exact=True)
    assert best_fast == best_ref
    for a, b in zip(sols_fast, sols_ref):
        assert np.array_equal(a.table["P_ress_W"].to_numpy(), b.table["P_ress_W"].to_numpy(), equal_nan=True)
        assert a.fuel_g == b.fuel_g


def test_choose_takes_the_first_least_admissible_candidate_or_gives_up():
    U = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
    d = -U * 0.01
    c = np.array([0.0, 0.5, 1.0, np.inf, 2.0])
    z = np.array([0.5, 0.5, 0.985])
    Kd, Kc = np.array([100.0, 0.0, 100.0]), np.array([100.0, 0.0, 100.0])
    m = _causal_loops.choose(z, U, d, c, Kd, Kc, 0.3, 1.0)
    H = c[None, :] + Kd[:, None] * d[None, :]
    ok = (z[:, None] + d[None, :] <= 1.0) & np.isfinite(c)[None, :]
    assert list(m) == list(np.argmin(np.where(ok, H, np.inf), axis=1))
    assert _causal_loops.choose(z, U, d, c, Kd, Kc, 0.3, 0.31) is None  # no candidate lands in the window


@pytest.mark.parametrize("shape", ["convex", "collinear", "rough"])
def test_the_search_of_a_batch_is_the_plain_loop_to_the_bit(shape):
    """A batch of strategies (the bisection search over the convex runs, the plain loop over the
    others) chooses numpy's first least admissible candidate: convex runs (with the appended u = 0),
    exactly collinear stretches (ties in exact arithmetic), a non-convex step, windows that cut the
    runs and coefficients on either side of every slope."""
    rng = np.random.default_rng({"convex": 1, "collinear": 2, "rough": 3}[shape])
    U = np.append(np.linspace(-30e3, 60e3, 400), 0.0)
    d = -(U + 1e-6 * U**2 * np.sign(U)) * 1e-7  # decreasing, a kink at 0
    c = np.where(U >= 0, 0.15 + 1e-4 * (60e3 - U), 0.15 + 1e-4 * 60e3 - 0.5e-4 * U) * 1e-2
    if shape == "collinear":
        c = np.where(U > 20e3, c[np.searchsorted(U, 20e3)], c)  # a flat stretch: many exact ties
    elif shape == "rough":
        c = c + rng.normal(0.0, 1e-4, U.size)
    B = 64
    z = rng.uniform(0.3, 0.4, B)
    # around the slopes dc/dd (~ -10: interior minima), exactly 0 (the flat stretch's ties), far off
    sl = np.diff(c[:-1]) / np.diff(d[:-1])
    Kd, Kc = (np.concatenate([-rng.uniform(sl[part].min(), sl[part].max(), B - 16), np.zeros(8),
                              rng.uniform(-2e3, 2e3, 8)]) for part in (U[:-2] >= 0, U[:-2] < 0))
    m = _causal_loops.choose(z, U, d, c, Kd, Kc, 0.3 - 1e-12, 0.4 + 1e-12)
    K = np.where(U[None, :] >= 0, Kd[:, None], Kc[:, None])
    H = c[None, :] + K * d[None, :]
    nxt = z[:, None] + d[None, :]
    ok = (nxt >= 0.3 - 1e-12) & (nxt <= 0.4 + 1e-12)
    ref = np.argmin(np.where(ok, H, np.inf), axis=1)
    assert m is not None and list(m) == list(ref)
    assert shape != "convex" or len(set(ref[:B - 16])) > 20  # interior choices, not only the ends
