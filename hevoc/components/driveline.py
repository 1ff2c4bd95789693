"""The driveline of the P2 parallel hybrid: road load at the wheel, final drive, gearbox, torque
coupler, with the conventions of the data (``hevoc/data/p2/data.json``, DynaProg's ``hev.m``).

- :class:`RoadLoad`: wheel speed ``v / r``, acceleration ``a / r`` and torque
  ``T_wh = [w != 0] (m g (c0 + c1 v) + C_a v^2 + m a) r + [w != 0] T_axle`` (no grade, no
  rotating-mass factor; negative when braking; the axle drag is added whenever the wheel turns).
- :class:`FinalDrive`: ``w = i w_wh``, ``T = T_wh / i + L [T_wh > 0] - L [T_wh <= 0]``.
- :class:`Gearbox`: ratio ``i_g`` (the final ratio folded in), efficiency ``eta`` from the
  speed x torque map of each gear at the gearbox **output** (final-drive input), linear
  extrapolation, clipped to ``[2^-52, 1]``; the loss of the data's code:
  ``(1 - eta) T / (eta i_g)`` driving (``T > 0``, ``eta > eps``), ``T i_g`` driving with
  ``eta == eps`` (a product, as the code says), ``(1 - eta) T / i_g`` braking (so the braking
  torque at the shaft is *larger* in magnitude than the lossless one); shaft torque
  ``T / i_g + loss + J alpha``.
- :class:`TorqueCoupler`: ideal, ``w_em = rho w_s``, ``T_em = T_em_s / rho``.

Examples
--------
>>> import casadi as ca
>>> gb = Gearbox.from_data()
>>> round(gb.ratios[0], 6), gb.n_gears
(13.195, 5)
>>> T, eta = ca.SX.sym("T"), ca.SX.sym("eta")
>>> f = ca.Function("f", [T, eta], [gb.shaft_torque_Nm(T, eta, 2.0, 0.0)])
>>> float(f(100.0, 0.5)), float(f(-100.0, 0.5))  # driving: T / (i eta); braking: (2 - eta) T / i
(100.0, -75.0)
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from ..errors import ParameterError
from .lookup import Table2D

__all__ = ["RoadLoad", "FinalDrive", "Gearbox", "TorqueCoupler", "EFFICIENCY_FLOOR"]

#: the floor of the gearbox efficiency (MATLAB's eps, 2^-52)
EFFICIENCY_FLOOR = 2.0 ** -52


def _from(data):
    from . import p2_data

    return data or p2_data.load()


@dataclasses.dataclass(frozen=True)
class RoadLoad:
    """Vehicle road load at the wheel.

    Parameters
    ----------
    mass_kg : float
    gravity_mps2 : float
    rolling_coefficient : float
        ``c0``.
    rolling_coefficient_spm : float
        ``c1``, s/m (rolling force ``m g (c0 + c1 v)``).
    aero_coefficient_Ns2pm2 : float
        ``C_a = rho C_d A / 2``, N/(m/s)^2.
    wheel_radius_m : float
    axle_loss_Nm : float
        Constant drag torque at the axle while the wheel turns.
    """

    mass_kg: float
    gravity_mps2: float
    rolling_coefficient: float
    rolling_coefficient_spm: float
    aero_coefficient_Ns2pm2: float
    wheel_radius_m: float
    axle_loss_Nm: float

    def __post_init__(self) -> None:
        if self.mass_kg <= 0 or self.wheel_radius_m <= 0:
            raise ParameterError(f"road load: mass_kg and wheel_radius_m must be > 0, got {self.mass_kg}, "
                                 f"{self.wheel_radius_m}")

    @classmethod
    def from_data(cls, data: dict | None = None) -> "RoadLoad":
        v = _from(data)["vehicle"]
        return cls(float(v["mass_kg"]), float(v["gravity_mps2"]), float(v["first_rrc"]), float(v["second_rrc_s_per_m"]),
                   float(v["aero_coeff_N_per_mps2"]), float(v["wheel_radius_m"]), float(v["axle_loss_Nm"]))

    def wheel_speed_radps(self, v_mps):
        return v_mps / self.wheel_radius_m

    def wheel_accel_radps2(self, a_mps2):
        return a_mps2 / self.wheel_radius_m

    def wheel_torque_Nm(self, v_mps, a_mps2):
        """Wheel torque, N m (SX or numbers): zero at standstill, the axle drag added while moving."""
        moving = self.wheel_speed_radps(v_mps) != 0
        F = (self.mass_kg * self.gravity_mps2 * (self.rolling_coefficient + self.rolling_coefficient_spm * v_mps)
             + self.aero_coefficient_Ns2pm2 * v_mps ** 2 + self.mass_kg * a_mps2)
        return ca.if_else(moving, F * self.wheel_radius_m + self.axle_loss_Nm, 0.0)


@dataclasses.dataclass(frozen=True)
class FinalDrive:
    """Final drive: ratio, constant loss torque, inertia (the P2 data folds its 4.06 ratio into
    the gearbox: ratio 1, loss 0)."""

    ratio: float = 1.0
    loss_Nm: float = 0.0
    inertia_kgm2: float = 0.0

    def __post_init__(self) -> None:
        if self.ratio <= 0 or self.loss_Nm < 0 or self.inertia_kgm2 < 0:
            raise ParameterError(f"final drive: need ratio > 0, loss_Nm >= 0, inertia_kgm2 >= 0; got {self}")

    @classmethod
    def from_data(cls, data: dict | None = None) -> "FinalDrive":
        f = _from(data)["final_drive"]
        return cls(float(f["ratio"]), float(f["loss_Nm"]), float(f["inertia_kg_m2"]))

    def input_speed_radps(self, w_wheel_radps):
        return self.ratio * w_wheel_radps

    def input_torque_Nm(self, T_wheel_Nm):
        """``T_wh / i + L [T_wh > 0] - L [T_wh <= 0]`` (SX)."""
        return T_wheel_Nm / self.ratio + ca.if_else(T_wheel_Nm > 0, self.loss_Nm, -self.loss_Nm)


@dataclasses.dataclass(frozen=True)
class Gearbox:
    """A gearbox of ``n`` gears with an efficiency map per gear (see the module docstring).

    Parameters
    ----------
    ratios : sequence of float
        Overall ratio of each gear (input speed / final-drive speed), gear 1 first.
    speed_axis_radps, torque_axis_Nm : sequence of float
        Axes of the efficiency map (output speed, output torque).
    efficiency_map : nested sequence
        ``[i][j][g]`` at (speed i, torque j, gear g + 1).
    inertia_kgm2 : float
    """

    ratios: tuple
    speed_axis_radps: tuple
    torque_axis_Nm: tuple
    efficiency_map: tuple
    inertia_kgm2: float = 0.0

    def __post_init__(self) -> None:
        r = np.asarray(self.ratios, dtype=float)
        if r.ndim != 1 or r.size < 1 or np.any(r <= 0):
            raise ParameterError(f"gearbox ratios must be positive numbers, got {self.ratios!r}")
        E = np.asarray(self.efficiency_map, dtype=float)
        if E.shape != (len(self.speed_axis_radps), len(self.torque_axis_Nm), r.size):
            raise ParameterError(f"gearbox efficiency map: need shape ({len(self.speed_axis_radps)}, "
                                 f"{len(self.torque_axis_Nm)}, {r.size}), got {E.shape}")
        if self.inertia_kgm2 < 0:
            raise ParameterError(f"gearbox inertia_kgm2 must be >= 0, got {self.inertia_kgm2}")
        object.__setattr__(self, "_tables", tuple(
            Table2D(f"gearbox_efficiency_{g + 1}", self.speed_axis_radps, self.torque_axis_Nm, E[:, :, g])
            for g in range(r.size)))

    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if k != "_eta_functions"}

    @classmethod
    def from_data(cls, data: dict | None = None) -> "Gearbox":
        g = _from(data)["gearbox"]
        m = g["efficiency_map"]
        return cls(tuple(g["ratios_including_final_drive"]), tuple(m["speed_axis_rad_s"]), tuple(m["torque_axis_Nm"]),
                   tuple(tuple(tuple(c) for c in row) for row in m["values"]), float(g["inertia_kg_m2"]))

    @property
    def n_gears(self) -> int:
        return len(self.ratios)

    def gear_index(self, gear: int) -> int:
        """0-based index of gear ``gear`` (1 .. n), or a ParameterError naming the valid gears."""
        if isinstance(gear, bool) or int(gear) != gear or not 1 <= int(gear) <= self.n_gears:
            raise ParameterError(f"gear {gear!r} does not exist; valid gears: 1..{self.n_gears}")
        return int(gear) - 1

    def efficiency(self, gear: int, w_out_radps, T_out_Nm):
        """Efficiency of gear ``gear`` at the output speed and torque: the bilinear map of that gear
        (linear extrapolation; the data's trilinear lookup at an integer gear), clipped to
        ``[EFFICIENCY_FLOOR, 1]`` (SX)."""
        eta = self._tables[self.gear_index(gear)](w_out_radps, T_out_Nm)
        return ca.fmin(ca.fmax(eta, EFFICIENCY_FLOOR), 1.0)

    def efficiency_values(self, gear: int, w_out_radps, T_out_Nm) -> np.ndarray:
        """:meth:`efficiency` evaluated on arrays (numbers in, numbers out; the gear's CasADi
        Function built once per gearbox: the map's symbolic lookup takes ~0.5 s to write)."""
        cache = self.__dict__.setdefault("_eta_functions", {})  # not a field: not compared, not pickled
        f = cache.get(gear)
        if f is None:
            w, T = ca.SX.sym("w"), ca.SX.sym("T")
            f = cache[gear] = ca.Function("eta", [w, T], [self.efficiency(gear, w, T)])
        a, b = np.broadcast_arrays(np.asarray(w_out_radps, dtype=float), np.asarray(T_out_Nm, dtype=float))
        out = f.map(a.size)(a.reshape(1, -1), b.reshape(1, -1))
        return np.asarray(out, dtype=float).reshape(a.shape)

    @staticmethod
    def shaft_torque_Nm(T_out_Nm, eta, ratio, alpha_in_radps2, inertia_kgm2: float = 0.0):
        """Input (shaft) torque from the output torque, efficiency and ratio, with the data's loss
        cases (module docstring) and the inertia torque ``J alpha`` (SX)."""
        loss = ca.if_else(T_out_Nm > 0,
                          ca.if_else(eta > EFFICIENCY_FLOOR, (1 - eta) * T_out_Nm / (eta * ratio), T_out_Nm * ratio),
                          (1 - eta) * T_out_Nm / ratio)
        return T_out_Nm / ratio + loss + inertia_kgm2 * alpha_in_radps2


@dataclasses.dataclass(frozen=True)
class TorqueCoupler:
    """An ideal torque coupler between the shaft and the machine: ``w_em = ratio w_shaft``."""

    ratio: float

    def __post_init__(self) -> None:
        if not self.ratio > 0:
            raise ParameterError(f"torque coupler ratio must be > 0, got {self.ratio!r}")

    @classmethod
    def from_data(cls, data: dict | None = None) -> "TorqueCoupler":
        return cls(float(_from(data)["torque_coupler"]["ratio_em_to_shaft"]))

    def machine_speed_radps(self, w_shaft_radps):
        return self.ratio * w_shaft_radps

    def machine_torque_Nm(self, T_shaft_side_Nm):
        return T_shaft_side_Nm / self.ratio
