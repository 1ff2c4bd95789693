"""The structure of the problem that PMP needs, answered once: :func:`analyse`."""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from ...errors import ParameterError
from .kernels import reduced

__all__ = ["Structure", "analyse"]


@dataclasses.dataclass(frozen=True)
class Structure:
    """What :func:`analyse` finds.

    Attributes
    ----------
    sinks : ndarray of bool (nx,)
        Per state: its co-state is identically zero (:attr:`hevoc.ocp.OCP.sinks`).
    unknowns : list of int
        Indices of the co-states the shooting finds.
    primary : int or None
        The unknown whose bounds are treated: ``zeta`` if shot, else the first.
    secondary : int or None
        The other unknown, or None; both None when every state is a sink (the controls then
        minimise the running cost alone).
    separable : bool
        Nothing the minimisation reads depends on a state: the vectorised rollout applies.
    """

    sinks: np.ndarray
    unknowns: list
    primary: int | None
    secondary: int | None
    separable: bool


def analyse(ocp) -> Structure:
    """What PMP needs to know of the problem's structure, answered once (:class:`Structure`).

    Raises
    ------
    ParameterError
        More than two co-states to shoot.

    Examples
    --------
    >>> import hevoc
    >>> from hevoc.ocp import from_problem
    >>> st = analyse(from_problem(hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")))
    >>> st.unknowns, st.primary, st.secondary, st.separable
    ([0], 0, None, True)
    """
    fn = ocp.functions
    r = reduced(fn)
    common = ca.vertcat(r.L, r.g, r.lo, r.hi, r.u)
    sinks = {i for i in range(fn.nx) if ocp.sinks[i]}
    unknowns = [i for i in range(fn.nx) if i not in sinks]
    if len(unknowns) > 2:
        names = ", ".join(ocp.state_names[i] for i in unknowns)
        raise ParameterError(f"PMP shoots at most two co-states; problem '{ocp.name}' has {len(unknowns)} "
                             f"({names}): use collocation or DP")
    names = ocp.state_names
    primary = names.index("zeta") if "zeta" in names and names.index("zeta") in unknowns else \
        (unknowns[0] if unknowns else None)
    secondary = next((i for i in unknowns if i != primary), None)
    priced_f = ca.vertcat(*[r.f[j] for j in unknowns])
    separable = not ca.depends_on(ca.vertcat(common, priced_f), fn.x)
    return Structure(sinks=np.array([i in sinks for i in range(fn.nx)]), unknowns=unknowns, primary=primary,
                     secondary=secondary, separable=bool(separable))
