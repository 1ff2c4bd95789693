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
