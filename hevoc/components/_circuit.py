"""The storage circuit both the battery and the ultracapacitor are: an open-circuit voltage
``V_oc`` behind a series resistance ``R`` (CasADi expressions or numbers), terminal power ``P``
positive when discharging, ``P = V_oc I - R I^2``.

On the stable branch, without cancellation (``R = 0`` allowed):
``I = 2 P / (V_oc + sqrt(V_oc^2 - 4 R P))`` and the charge-effectiveness (4.57)
``eps = V_oc I / P = 2 V_oc / (V_oc + sqrt(V_oc^2 - 4 R P))``, 1 at ``P = 0``.
"""

from __future__ import annotations

import casadi as ca


def current_A(voc, R, P_W):
    """Current delivering terminal power ``P_W``, A."""
    return 2 * P_W / (voc + ca.sqrt(voc**2 - 4 * R * P_W))


def effectiveness(voc, R, P_W):
    """Charge-effectiveness ``eps = V_oc I / P`` (4.57)."""
    return 2 * voc / (voc + ca.sqrt(voc**2 - 4 * R * P_W))


def soe_rate(voc, R, P_W, energy_J):
    """``d zeta/dt = -V_oc I / E`` (4.61), 1/s."""
    return -voc * current_A(voc, R, P_W) / energy_J


def terminal_power_W(voc, R, I_A):
    """Terminal power at current ``I_A``: ``V_oc I - R I^2``, W."""
    return voc * I_A - R * I_A**2
