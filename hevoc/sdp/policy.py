"""A stochastic-DP policy: the genset power over (SOE x power request), with what made it; saved
and reloaded as one ``.npz`` file (no pickles: plain arrays and a JSON string).

Examples
--------
>>> import numpy as np, tempfile, pathlib
>>> pol = SDPPolicy(zeta_grid=np.linspace(0.3, 0.4, 3), P_req_W=np.array([0.0, 1e4]),
...                 genset_W=np.array([[5e3, 15e3], [2e3, 12e3], [0.0, 9e3]]), value=np.zeros((3, 2)),
...                 chain_edges_W=np.array([-1e4, 5e3, 2e4]), transitions=np.array([[0.5, 0.4, 0.1], [0.3, 0.7, 0.0]]),
...                 meta={"problem": "demo"})
>>> float(pol.genset_W_at(0.35, 5e3))
7000.0
>>> path = pathlib.Path(tempfile.mkdtemp()) / "policy.npz"
>>> SDPPolicy.load(pol.save(path)).genset_W_at(0.35, 5e3) == pol.genset_W_at(0.35, 5e3)
True
"""

from __future__ import annotations

import json
import pathlib

import numpy as np

from ..errors import ParameterError

__all__ = ["SDPPolicy", "FORMAT"]

#: the file format's name and version, recorded in every saved policy
FORMAT = "hevoc-sdp-policy/1"
_ARRAYS = ("zeta_grid", "P_req_W", "genset_W", "value", "chain_edges_W", "transitions")


def _interp_index(grid, x):
    """Index ``j`` and weight ``a`` of the linear interpolation of ``x`` on ``grid`` (clamped)."""
    x = float(min(max(x, grid[0]), grid[-1]))
    j = int(min(max(np.searchsorted(grid, x, side="right") - 1, 0), grid.size - 2))
    a = (x - grid[j]) / (grid[j + 1] - grid[j])
    return j, a


class SDPPolicy:
    """The policy of a stochastic DP and the chain it was trained on.

    Parameters
    ----------
    zeta_grid : ndarray (Z,)
        The SOE grid, increasing.
    P_req_W : ndarray (W,)
        The power request of each driving state's representative step, increasing.
    genset_W : ndarray (Z, W)
        The genset's electric power the policy runs at each (SOE, driving state), W.
    value : ndarray (Z, W)
        The expected cost to the trip's end (cost units).
    chain_edges_W : ndarray (W + 1,)
        The bin edges of the chain.
    transitions : ndarray (W, W + 1)
        The chain's transition matrix (last column: the trip's end).
    meta : dict
        JSON-ready facts: problem, training cycles, formulation of the DP, grid sizes, step length.
    """

    def __init__(self, zeta_grid, P_req_W, genset_W, value, chain_edges_W, transitions, meta=None) -> None:
        self.zeta_grid = np.asarray(zeta_grid, dtype=float)
        self.P_req_W = np.asarray(P_req_W, dtype=float)
        self.genset_W = np.asarray(genset_W, dtype=float)
        self.value = np.asarray(value, dtype=float)
        self.chain_edges_W = np.asarray(chain_edges_W, dtype=float)
        self.transitions = np.asarray(transitions, dtype=float)
        self.meta = dict(meta or {})
        Z, W = self.zeta_grid.size, self.P_req_W.size
        if self.genset_W.shape != (Z, W) or self.value.shape != (Z, W) or self.transitions.shape != (W, W + 1):
            raise ParameterError(f"inconsistent SDP policy arrays: zeta grid {Z}, driving states {W}, genset "
                                 f"{self.genset_W.shape}, value {self.value.shape}, transitions {self.transitions.shape}")

    def genset_W_at(self, zeta: float, P_req_W: float) -> float:
        """The genset power at SOE ``zeta`` and request ``P_req_W``: bilinear in the SOE grid and the
        representatives' requests. Beyond the representatives' range it continues along the outermost
        pair, its slope kept in [0, 1] (the genset takes between none and all of the extra request:
        all of it above a policy trained on gentler cycles, which then does not run the storage at its
        limit for a request it never saw; none of a harder braking, which the storage absorbs)."""
        i, a = _interp_index(self.zeta_grid, zeta)
        r, g = self.P_req_W, self.genset_W
        col = (1 - a) * g[i] + a * g[i + 1]  # the genset power over the driving states at this SOE
        if r.size == 1:
            return float(col[0])
        if P_req_W <= r[0] or P_req_W >= r[-1]:
            j = 0 if P_req_W <= r[0] else r.size - 2
            slope = min(max((col[j + 1] - col[j]) / (r[j + 1] - r[j]), 0.0), 1.0)
            end = 0 if P_req_W <= r[0] else r.size - 1
            return float(col[end] + slope * (P_req_W - r[end]))
        j, b = _interp_index(r, P_req_W)
        return float((1 - b) * col[j] + b * col[j + 1])

    def costate_at(self, zeta: float, P_req_W: float) -> float:
        """``dV/dzeta`` (cost units per unit SOE) at ``zeta`` for the driving state nearest ``P_req_W``."""
        i, _ = _interp_index(self.zeta_grid, zeta)
        w = int(np.argmin(np.abs(self.P_req_W - P_req_W)))
        z = self.zeta_grid
        return float((self.value[i + 1, w] - self.value[i, w]) / (z[i + 1] - z[i]))

    def save(self, path) -> pathlib.Path:
        """Write the policy to ``path`` (``.npz``, atomically); returns the path."""
        from .. import _atomic

        path = pathlib.Path(path)
        meta = json.dumps({"format": FORMAT, **self.meta}, allow_nan=False)
        with _atomic.write_file(path, "wb") as fh:
            np.savez(fh, meta=np.array(meta), **{k: getattr(self, k) for k in _ARRAYS})
        return path

    @classmethod
    def load(cls, path) -> "SDPPolicy":
        """Read a policy written by :meth:`save`."""
        try:
            with np.load(pathlib.Path(path), allow_pickle=False) as data:
                meta = json.loads(str(data["meta"]))
                arrays = {k: data[k] for k in _ARRAYS}
        except (OSError, KeyError, ValueError) as exc:
            raise ParameterError(f"{str(path)!r} is not an SDP policy file written by hevoc ({exc})") from None
        if meta.pop("format", None) != FORMAT:
            raise ParameterError(f"{str(path)!r} is not an SDP policy of format {FORMAT}")
        return cls(meta=meta, **arrays)

    def __repr__(self) -> str:
        return (f"SDPPolicy({self.zeta_grid.size} SOE x {self.P_req_W.size} driving states, trained on "
                f"{', '.join(self.meta.get('train_cycles', [])) or '?'})")
