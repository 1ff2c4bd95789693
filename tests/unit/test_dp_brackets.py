"""The general DP's landing brackets (hevoc.ocp.dp.terminal.brackets): the pairs of consecutive
candidates of a line whose end states straddle a target, and with ``include_exact`` the candidates
that end on it exactly, in the documented order (target, point, candidate; brackets before exact
ends), on a hand-made case whose answer is written out."""

import types

import numpy as np

from hevoc.ocp.dp.kernels import BIG
from hevoc.ocp.dp.terminal import brackets


def _case():
    # two points, one state, two lines of three candidates (C = 6); end state = X + DX, binary
    # fractions so that the exact ends are exact
    X = np.array([[0.5], [0.25]])
    DX = np.array([[-0.25, 0.0, 0.25, -0.125, 0.125, 0.0625],   # ends 0.25 0.5 0.75 | 0.375 0.625 0.5625
                   [0.0625, 0.375, 0.5, 0.5, 0.25, 0.75]])[:, :, None]  # 0.3125 0.625 0.75 | 0.75 0.5 1.0
    COST = np.zeros((2, 6))
    COST[1, 1] = BIG  # infeasible: no pair through it
    return types.SimpleNamespace(line=3, C=6), X, DX, COST


def test_brackets_straddle_within_lines_only():
    arcs, X, DX, COST = _case()
    p, c, s, v, r0, r1 = brackets(arcs, X, DX, COST, [(0, 0.55)], include_exact=False)
    # point 0: 0.5 -> 0.75 (c 1), 0.375 -> 0.625 (c 3); the pair (2, 3) spans two lines; point 1:
    # the pairs through the infeasible candidate 1 left out, 0.75 -> 0.5 (c 3), 0.5 -> 1.0 (c 4)
    assert p.tolist() == [0, 0, 1, 1] and c.tolist() == [1, 3, 3, 4]
    assert s.tolist() == [0] * 4 and v.tolist() == [0.55] * 4
    np.testing.assert_allclose(r0, [-0.05, -0.175, 0.2, -0.05], atol=1e-15)
    np.testing.assert_allclose(r1, [0.2, 0.075, -0.05, 0.45], atol=1e-15)


def test_brackets_with_exact_ends_and_the_last_candidate():
    arcs, X, DX, COST = _case()
    # target 0.75: a strict bracket at point 1 (c 4: 0.5 -> 1.0), then the exact ends: point 0 at
    # c 2, point 1 at c 2 and c 3, each as the pair it starts (r0 = 0); target 1.0: point 1's last
    # candidate (c 5) as the pair it ends, (4, 5) with r1 = 0
    p, c, s, v, r0, r1 = brackets(arcs, X, DX, COST, [(0, 0.75), (0, 1.0)], include_exact=True)
    assert p.tolist() == [1, 0, 1, 1, 1]
    assert c.tolist() == [4, 2, 2, 3, 4]
    assert v.tolist() == [0.75] * 4 + [1.0]
    assert r0.tolist() == [-0.25, 0.0, 0.0, 0.0, -0.5]
    assert r1.tolist() == [0.25, -0.375, 0.0, -0.25, 0.0]
    # without the exact ends only the strict bracket is left (an end on the target is no sign change)
    p, c, *_ = brackets(arcs, X, DX, COST, [(0, 0.75), (0, 1.0)], include_exact=False)
    assert p.tolist() == [1] and c.tolist() == [4]


def test_brackets_of_single_candidate_lines_need_exact_ends():
    arcs, X, DX, COST = _case()
    arcs.line = 1  # no pairs within a line of one candidate
    assert brackets(arcs, X, DX, COST, [(0, 0.55)], include_exact=False)[0].size == 0
    p, c, s, v, r0, r1 = brackets(arcs, X, DX, COST, [(0, 0.5625)], include_exact=True)
    assert p.tolist() == [0] and c.tolist() == [4] and r0.tolist() == [0.0625] and r1.tolist() == [0.0]
