"""Vehicle road load and traction drive: the electric power request of a speed trace.

The request is computed once per cycle step with a quasi-static backward model
(DESIGN.md section 4, the discretisation behind the reference figures). For the
step ``k`` from ``t_k`` to ``t_{k+1}`` of length ``h_k``::

    a_k    = (v_{k+1} - v_k) / h_k                    mean acceleration
    vbar_k = (v_k + v_{k+1}) / 2                      mean speed
    F_k    = m a_k + 1/2 rho CdA vbar_k^2 + c_r m g [vbar_k > 0] + m g sin(grade_k)
    P_wheel_k = F_k vbar_k
    P_em_k = P_wheel_k / eta   if P_wheel_k > 0   else   P_wheel_k * eta
    P_req_k = P_em_k + P_acc

with ``grade_k`` the mean of the two samples' grades and ``m`` the vehicle's mass, or the
mean of the two samples' masses when the cycle carries a mass (a refuse truck filling up). The traction motor's
electric power is limited to ``[-P_em_max, P_em_max]``: regenerative power
beyond the limit goes to the friction brakes; a traction request beyond it is an
infeasible step (see :func:`power_request`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .._checks import nonnegative, positive
from ..errors import InfeasibleProblemError, ParameterError

__all__ = ["Vehicle", "Traction", "RoadLoad", "power_request"]

GRAVITY_MPS2 = 9.81


@dataclasses.dataclass(frozen=True)
class Vehicle:
    """Road-load parameters of the vehicle.

    Parameters
    ----------
    mass_kg : float
        Vehicle test mass, kg (> 0).
    drag_area_m2 : float
        Drag coefficient times frontal area C_d A, m^2 (>= 0).
    rolling_coefficient : float
        Rolling-resistance coefficient c_r (>= 0).
    air_density_kgpm3 : float
        Air density, kg/m^3 (> 0).
    gravity_mps2 : float
        Gravitational acceleration, m/s^2.
    """

    mass_kg: float
    drag_area_m2: float
    rolling_coefficient: float
    air_density_kgpm3: float = 1.2
    gravity_mps2: float = GRAVITY_MPS2

    def __post_init__(self) -> None:
        positive(self.mass_kg, "vehicle.mass_kg")
        nonnegative(self.drag_area_m2, "vehicle.drag_area_m2")
        nonnegative(self.rolling_coefficient, "vehicle.rolling_coefficient")
        positive(self.air_density_kgpm3, "vehicle.air_density_kgpm3")
        positive(self.gravity_mps2, "vehicle.gravity_mps2")


@dataclasses.dataclass(frozen=True)
class Traction:
    """Traction motor and drivetrain, seen from the electric bus.

    Parameters
    ----------
    efficiency : float
        Motor plus drivetrain efficiency, the same in both directions, in (0, 1].
    power_max_W : float
        Motor electric power limit, W (> 0), both directions.
    accessory_power_W : float
        Electric accessory load, W (>= 0), constant.
    """

    efficiency: float
    power_max_W: float
    accessory_power_W: float = 0.0

    def __post_init__(self) -> None:
        eta = positive(self.efficiency, "traction.efficiency")
        if eta > 1:
            raise ParameterError(f"traction.efficiency must lie in (0, 1], got {self.efficiency!r}")
        positive(self.power_max_W, "traction.power_max_W")
        nonnegative(self.accessory_power_W, "traction.accessory_power_W")


@dataclasses.dataclass(frozen=True)
class RoadLoad:
    """Per-step results of :func:`power_request` (arrays of ``n_steps`` values)."""

    speed_mean_mps: np.ndarray
    accel_mps2: np.ndarray
    P_wheel_W: np.ndarray
    P_em_W: np.ndarray
    P_req_W: np.ndarray
    P_em_brake_W: np.ndarray  # regenerative power beyond the motor limit, sent to the brakes (>= 0)
    unmet_W: np.ndarray  # traction power beyond the motor limit, only when capping (>= 0)


def power_request(cycle, vehicle: Vehicle, traction: Traction, cap: bool = False) -> RoadLoad:
    """Electric power request of ``cycle`` at the bus, per step.

    Parameters
    ----------
    cycle : hevoc.cycles.Cycle
    vehicle : Vehicle
    traction : Traction
    cap : bool
        If False (default), a step whose motor power exceeds ``traction.power_max_W`` raises
        :class:`~hevoc.errors.InfeasibleProblemError`. If True, the request is capped at the
        limit and the unmet power is returned in ``unmet_W``.

    Examples
    --------
    >>> from hevoc import cycles
    >>> rl = power_request(cycles.load("udds"), Vehicle(1900, 1.0, 0.009), Traction(0.88, 150e3, 1e3))
    >>> round(float(rl.P_req_W.max()) / 1e3, 1)
    47.1
    """
    h = cycle.step_s
    v0, v1 = cycle.speed_mps[:-1], cycle.speed_mps[1:]
    a = (v1 - v0) / h
    vbar = 0.5 * (v0 + v1)
    grade = 0.5 * (cycle.grade_rad[:-1] + cycle.grade_rad[1:])
    m = vehicle.mass_kg if getattr(cycle, "mass_kg", None) is None else cycle.step_mean("mass_kg")
    g = vehicle.gravity_mps2
    force = (
        m * a
        + 0.5 * vehicle.air_density_kgpm3 * vehicle.drag_area_m2 * vbar**2
        + vehicle.rolling_coefficient * m * g * (vbar > 0)
        + m * g * np.sin(grade)
    )
    p_wheel = force * vbar
    eta = traction.efficiency
    p_em = np.where(p_wheel > 0, p_wheel / eta, p_wheel * eta)
    limit = traction.power_max_W
    over = np.flatnonzero(p_em > limit)
    unmet = np.zeros_like(p_em)
    if over.size and not cap:
        worst = over[np.argmax(p_em[over])]
        raise InfeasibleProblemError(
            f"cycle '{cycle.name}': the traction motor cannot follow the trace at "
            f"{over.size} step(s) (first at step {over[0]}, t = {cycle.time_s[over[0]]:g} s; "
            f"worst at step {worst}: {p_em[worst] / 1e3:.1f} kW requested, limit "
            f"{limit / 1e3:.1f} kW); raise traction.power_max_W or pass cap=True "
            "(--cap-power) to cap the request and report the unmet energy"
        )
    if over.size:
        unmet[over] = p_em[over] - limit
    em_brake = np.where(p_em < -limit, -limit - p_em, 0.0)
    p_em_lim = np.clip(p_em, -limit, limit)
    return RoadLoad(
        speed_mean_mps=vbar,
        accel_mps2=a,
        P_wheel_W=p_wheel,
        P_em_W=p_em_lim,
        P_req_W=p_em_lim + traction.accessory_power_W,
        P_em_brake_W=em_brake,
        unmet_W=unmet,
    )
