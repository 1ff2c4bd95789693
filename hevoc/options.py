"""Typed options of every method: frozen dataclasses, validated on construction, defaults in one place.

Each method has one options class; :func:`hevoc.solve` builds it from the keyword options (an
unknown name is rejected with the nearest valid one), the method's function takes the same
names with these defaults, the command line builds its flags from the fields
(:func:`cli_fields`), and every Solution records the options that made it
(``solution.options``, and ``scalars["options"]`` in its JSON).

Validation here is what needs no problem (types, signs, ranges, choices); what depends on the
problem (a reference SOE within the bounds, a per-step array of the right length) stays with
the method.

Examples
--------
>>> DPOptions(grid_soe=301).grid_soe
301
>>> DPOptions(grid_soe=2)
Traceback (most recent call last):
...
hevoc.errors.ParameterError: grid_soe must be an integer >= 3, got 2
>>> options_for("series", "dp").from_kwargs({"grid_sco": 3})
Traceback (most recent call last):
...
hevoc.errors.UnknownKeyError: unknown key 'grid_sco' in options of method 'dp' (did you mean 'grid_soe'?); valid keys: grid_control, grid_soe, quiet
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
from typing import ClassVar

import numpy as np

from ._checks import reject_unknown
from .errors import ParameterError

__all__ = ["Options", "CollocationOptions", "DPOptions", "PMPOptions", "ECMSOptions", "IECMSOptions",
           "AECMSOptions", "RuleOptions", "MPCOptions", "SDPOptions", "OcpCollocationOptions", "OcpDPOptions", "OcpPMPOptions", "OcpECMSOptions", "OcpIECMSOptions",
           "options_for", "cli_fields", "takes", "OPTIONS"]


# -- field validators --------------------------------------------------------------------------
def _int_at_least(lo):
    def check(v, name):
        if isinstance(v, bool) or not isinstance(v, (numbers.Integral, np.integer)) or v < lo:
            raise ParameterError(f"{name} must be an integer >= {lo}, got {v!r}")
    return check


def _int_between(lo, hi, label=None):
    def check(v, name):
        if isinstance(v, bool) or not isinstance(v, (numbers.Integral, np.integer)) or not lo <= v <= hi:
            raise ParameterError(f"{label or name} must be {lo} to {hi}, got {v!r}")
    return check


def _number(lo=-math.inf, strict=False, optional=False):
    def check(v, name):
        if v is None and optional:
            return
        ok = not isinstance(v, bool) and isinstance(v, numbers.Real) and math.isfinite(float(v))
        if not ok or (float(v) <= lo if strict else float(v) < lo):
            rel = ">" if strict else ">="
            bound = "" if lo == -math.inf else f" {rel} {lo:g}"
            raise ParameterError(f"{name} must be a finite number{bound}{' or None' if optional else ''}, got {v!r}")
    return check


def _choice(*valid):
    def check(v, name):
        if v not in valid:
            from ._checks import nearest

            raise ParameterError(f"unknown {name} {v!r}{nearest(str(v), valid)}; valid: {', '.join(valid)}")
    return check


def _bool(optional=False):
    def check(v, name):
        if not (isinstance(v, (bool, np.bool_)) or (optional and v is None)):
            raise ParameterError(f"{name} must be True or False{' (or None)' if optional else ''}, got {v!r}")
    return check


def _anything(v, name):
    return None


def _dict_or_none(v, name):
    if v is not None and not isinstance(v, dict):
        raise ParameterError(f"{name} must be a dict of option names to values (or None), got {v!r}")


def _field(default, check, help, cli=True, metavar=None):
    """A dataclass field with its validator and command-line help (``cli=False``: Python only)."""
    return dataclasses.field(default=default, metadata={"check": check, "help": help, "cli": cli, "metavar": metavar})


@dataclasses.dataclass(frozen=True)
class Options:
    """Base of the options classes: validation on construction, ``to_dict``, ``from_kwargs``."""

    method: ClassVar[str] = ""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            f.metadata.get("check", _anything)(getattr(self, f.name), f.name)

    @classmethod
    def names(cls) -> list[str]:
        return [f.name for f in dataclasses.fields(cls)]

    @classmethod
    def from_kwargs(cls, kwargs: dict) -> "Options":
        """The options of ``kwargs``, an unknown name rejected with the nearest valid one."""
        reject_unknown(kwargs, cls.names(), f"options of method '{cls.method}'")
        return cls(**kwargs)

    def kwargs(self) -> dict:
        """The options as keyword arguments of the method's function."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def to_dict(self) -> dict:
        """JSON-ready values (an array as a list, a Solution or other object by its type name)."""
        def clean(v):
            if v is None or isinstance(v, (bool, str)):
                return v
            if isinstance(v, (numbers.Integral, np.integer)):
                return int(v)
            if isinstance(v, (numbers.Real, np.floating)):
                return float(v) if math.isfinite(float(v)) else None
            if isinstance(v, dict):
                return {str(k): clean(x) for k, x in v.items()}
            if isinstance(v, (list, tuple, np.ndarray)):
                return [clean(x) for x in np.asarray(v, dtype=object).ravel().tolist()]
            return f"<{type(v).__name__}>"
        return {"method": self.method, **{k: clean(v) for k, v in self.kwargs().items()}}


# -- the one-state series hybrid ---------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class CollocationOptions(Options):
    """Options of :func:`hevoc.collocation.solve_collocation`."""

    method: ClassVar[str] = "collocation"
    transcription: str = _field("auto", _choice("trapezoidal", "radau", "rk4", "auto"),
                                "auto (trapezoidal, or rk4 when the rates depend on the SOE), trapezoidal, rk4 or radau")
    degree: int = _field(3, _int_between(1, 5, "Radau degree"), "Radau degree, 1 to 5")
    intervals_per_step: int = _field(1, _int_at_least(1), "finer mesh: intervals per cycle step")
    steps_per_interval: int = _field(1, _int_at_least(1), "coarser mesh (trapezoidal): cycle steps per interval")
    warm_start: object = _field(None, _anything, "an earlier Solution to start from", cli=False)
    start: str = _field("pmp", _choice("pmp", "primal", "zero"), "starting point without a warm start: pmp, primal or zero")
    tol: float = _field(1e-10, _number(0.0, strict=True), "collocation: Ipopt's convergence tolerance")
    max_iter: int = _field(1000, _int_at_least(1), "Ipopt's iteration limit")
    ipopt_options: dict | None = _field(None, _dict_or_none, "further Ipopt options", cli=False)
    verbose: bool = _field(False, _bool(), "print Ipopt's iteration log")


@dataclasses.dataclass(frozen=True)
class DPOptions(Options):
    """Options of :func:`hevoc.dp.solve_dp`."""

    method: ClassVar[str] = "dp"
    grid_soe: int = _field(601, _int_at_least(3), "DP: SOE grid points")
    grid_control: int = _field(201, _int_at_least(2), "candidate controls per step (DP, PMP, ECMS family)")
    quiet: bool | None = _field(None, _bool(optional=True), "True: no progress bar; False: always one; None: "
                                "where someone watches (hevoc.progress)", cli=False)


@dataclasses.dataclass(frozen=True)
class PMPOptions(Options):
    """Options of :func:`hevoc.pmp.solve_pmp`."""

    method: ClassVar[str] = "pmp"
    grid_control: int = _field(201, _int_at_least(2), "candidate controls per step (DP, PMP, ECMS family)")
    tol_soe: float = _field(1e-10, _number(0.0, strict=True), "PMP: tolerance of the terminal SOE")


_PENALTY_ON = _field(None, _bool(optional=True), "ECMS family: use the SOE penalty (4.82) (default: by mode)")
_ZETA_REF = _field(None, _anything, "ECMS family: reference SOE of the penalty")


@dataclasses.dataclass(frozen=True)
class ECMSOptions(Options):
    """Options of :func:`hevoc.ecms.solve_ecms`."""

    method: ClassVar[str] = "ecms"
    s_dis: float = _field(2.8, _number(0.0), "ECMS: discharge equivalence factor")
    s_chg: float = _field(2.8, _number(0.0), "ECMS: charge equivalence factor")
    penalty_on: bool | None = _PENALTY_ON
    zeta_ref: float | None = _field(None, _number(optional=True), "ECMS family: reference SOE of the penalty")
    n_p1: int = _field(1, _int_at_least(0), "ECMS family: penalty exponent 2 n + 1 below the reference")
    n_p2: int = _field(1, _int_at_least(0), "ECMS family: penalty exponent 2 n + 1 above the reference")
    grid_control: int = _field(201, _int_at_least(2), "candidate controls per step (DP, PMP, ECMS family)")


def _optional_int_at_least(lo):
    check = _int_at_least(lo)

    def f(v, name):
        if v is not None:
            check(v, name)
    return f


@dataclasses.dataclass(frozen=True)
class IECMSOptions(Options):
    """Options of :func:`hevoc.ecms.solve_iecms`."""

    method: ClassVar[str] = "iecms"
    lambda0_g: float | None = _field(None, _number(optional=True), "i-ECMS: co-state in g (default: from PMP)")
    penalty_on: bool | None = _PENALTY_ON
    zeta_ref: object = _ZETA_REF
    n_p1: int | None = _field(None, _optional_int_at_least(0), "ECMS family: penalty exponent 2 n + 1 below the reference")
    n_p2: int | None = _field(None, _optional_int_at_least(0), "ECMS family: penalty exponent 2 n + 1 above the reference")
    preview_s: float = _field(60.0, _number(0.0), "i-ECMS / A-ECMS: preview of the power request for the reserve, s")
    grid_control: int = _field(201, _int_at_least(2), "candidate controls per step (DP, PMP, ECMS family)")


@dataclasses.dataclass(frozen=True)
class AECMSOptions(Options):
    """Options of :func:`hevoc.ecms.solve_aecms`."""

    method: ClassVar[str] = "aecms"
    k_p: float | None = _field(None, _number(optional=True), "A-ECMS: proportional gain (default: from the co-state)")
    k_i: float | None = _field(None, _number(optional=True), "A-ECMS: integral gain")
    zeta_ref: float | None = _field(None, _number(optional=True), "ECMS family: reference SOE of the penalty")
    cd_margin: float = _field(0.02, _number(0.0), "A-ECMS: margin above zeta_min in the plug-in mode")
    preview_s: float = _field(60.0, _number(0.0), "i-ECMS / A-ECMS: preview of the power request for the reserve, s")
    grid_control: int = _field(201, _int_at_least(2), "candidate controls per step (DP, PMP, ECMS family)")


@dataclasses.dataclass(frozen=True)
class RuleOptions(Options):
    """Options of :func:`hevoc.rules.solve_rule` (the defaults that depend on the problem, the
    thresholds and the genset's power, are derived by the method)."""

    method: ClassVar[str] = "rule"
    rule: str = _field("thermostat", _choice("thermostat", "follower"), "rule-based: thermostat or follower")
    zeta_on: float | None = _field(None, _number(optional=True),
                                   "thermostat: SOE at which the genset switches on (default: a quarter of the "
                                   "window above zeta_min)")
    zeta_off: float | None = _field(None, _number(optional=True),
                                    "thermostat: SOE at which it switches off (default: a quarter of the window "
                                    "below zeta_max)")
    genset_on_W: float | None = _field(None, _number(0.0, strict=True, optional=True),
                                       "thermostat: genset electric power while on, W (default: a quarter of its "
                                       "range)")
    zeta_ref: float | None = _field(None, _number(optional=True), "follower / MPC: the SOE it steers to "
                                    "(default: the initial SOE)")
    recharge_s: float | None = _field(None, _number(0.0, strict=True, optional=True),
                                      "follower: time constant of the SOE correction, s (default: from the SOE "
                                      "window and the genset's range)")

    #: the options each rule uses (beside ``rule``)
    USES: ClassVar[dict] = {"thermostat": ("zeta_on", "zeta_off", "genset_on_W"), "follower": ("zeta_ref", "recharge_s")}

    def __post_init__(self) -> None:
        super().__post_init__()
        other = "follower" if self.rule == "thermostat" else "thermostat"
        given = [k for k in self.USES[other] if getattr(self, k) is not None]
        if given:
            raise ParameterError(f"{', '.join(f'{k}={getattr(self, k)!r}' for k in given)}: an option of rule "
                                 f"'{other}', not of rule={self.rule!r}")
        if self.zeta_on is not None and self.zeta_off is not None and not self.zeta_on < self.zeta_off:
            raise ParameterError(f"zeta_on={self.zeta_on!r} must be below zeta_off={self.zeta_off!r} (the "
                                 "thermostat's hysteresis band)")


def _predictor(v, name):
    if callable(v):
        return
    _choice("perfect", "constant", "decay")(v, name)


@dataclasses.dataclass(frozen=True)
class MPCOptions(Options):
    """Options of :func:`hevoc.mpc.solve_mpc`."""

    method: ClassVar[str] = "mpc"
    horizon_s: float = _field(30.0, _number(0.0, strict=True), "MPC: length of each horizon, s")
    every_s: float = _field(1.0, _number(0.0, strict=True), "MPC: re-solve every this many seconds")
    predictor: object = _field("perfect", _predictor, "MPC: perfect, constant (speed) or decay (exponentially "
                               "decaying speed); a callable from Python")
    decay_s: float = _field(20.0, _number(0.0, strict=True), "MPC: time constant of the decay predictor, s")
    costate_source: str = _field("cs", _choice("cs", "adaptive"), "MPC: terminal co-state from the "
                                 "charge-sustaining optimum (cs) or adapted from the SOE (adaptive)")
    lambda0_g: float | None = _field(None, _number(optional=True), "MPC: terminal co-state in g (overrides "
                                     "costate_source)")
    zeta_ref: float | None = _field(None, _number(optional=True), "follower / MPC: the SOE it steers to "
                                    "(default: the initial SOE)")
    soe_weight: float = _field(0.1, _number(0.0), "MPC: weight of the terminal steering to the SOE reference")
    transcription: str = _field("auto", _choice("auto", "trapezoidal", "rk4"),
                                "auto (trapezoidal, or rk4 when the rates depend on the SOE), trapezoidal, rk4 or radau")
    tol: float = _field(1e-8, _number(0.0, strict=True), "MPC: Ipopt's tolerance per horizon")
    max_iter: int = _field(200, _int_at_least(1), "Ipopt's iteration limit")
    ipopt_options: dict | None = _field(None, _dict_or_none, "further Ipopt options", cli=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.every_s > self.horizon_s:
            raise ParameterError(f"every_s={self.every_s!r} exceeds horizon_s={self.horizon_s!r}: a plan would be "
                                 "applied beyond its horizon")


def _policy(v, name):
    if v is None or isinstance(v, str) or type(v).__name__ in ("SDPPolicy", "PosixPath", "WindowsPath"):
        return
    raise ParameterError(f"{name} must be an SDPPolicy or the path of a saved one (.npz), got {v!r:.80}")


def _cycles_or_none(v, name):
    if v is None:
        return
    if isinstance(v, (str, bytes)) or not hasattr(v, "__iter__") or not len(v):
        raise ParameterError(f"{name} must be a non-empty list of cycles (built-in names, CSV paths or Cycles), "
                             f"got {v!r:.80}")


@dataclasses.dataclass(frozen=True)
class SDPOptions(Options):
    """Options of :func:`hevoc.sdp.solve_sdp`."""

    method: ClassVar[str] = "sdp"
    train_cycles: tuple | None = _field(None, _cycles_or_none, "SDP: training cycles (default: the built-in ones "
                                        "other than the problem's own)", cli=False)
    policy: str | SDPPolicy | None = _field(None, _policy, "SDP: a trained policy (.npz) to run instead of "
                                            "training one", metavar="FILE.npz")
    bins: int = _field(24, _int_at_least(1), "SDP: power-request bins of the Markov chain")
    grid_soe: int = _field(121, _int_at_least(3), "DP: SOE grid points")
    grid_control: int = _field(201, _int_at_least(2), "candidate controls per step (DP, PMP, ECMS family)")
    terminal_costate_g: float | None = _field(None, _number(optional=True), "SDP: price of the SOE at the trip's "
                                              "end, g per unit (default: from the training cycles)")
    band: float | None = _field(None, _number(0.0, optional=True), "SDP: half-width of the charge-sustaining "
                                "terminal set (default 0.01; none for a free final SOE)")
    band_penalty: float | None = _field(None, _number(0.0, optional=True), "SDP: price of the SOE outside the "
                                        "terminal set, in multiples of the terminal co-state (default 10)")

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.policy is not None:
            given = [f.name for f in dataclasses.fields(self) if f.name not in ("policy",)
                     and getattr(self, f.name) != f.default]
            if given:
                raise ParameterError(f"{', '.join(given)}: training options, but a trained policy is given "
                                     f"(policy={self.policy!r:.60}); give one or the other")


# -- the general model ---------------------------------------------------------------------------
def _state_map(kind):
    def check(v, name):
        if v is None:
            return
        if not isinstance(v, dict):
            raise ParameterError(f"{name} must be a dict {{state name: {kind}}}, got {v!r}")
    return check


def _points(v, name):
    pts = (v,) if np.isscalar(v) else tuple(v)
    if not pts or any(isinstance(p, bool) or not isinstance(p, (numbers.Integral, np.integer)) or p < 2 for p in pts):
        raise ParameterError(f"{name} must be an integer >= 2 (or one per gridded control), got {v!r}")


@dataclasses.dataclass(frozen=True)
class OcpCollocationOptions(Options):
    """Options of :func:`hevoc.ocp.collocation.solve_collocation`."""

    method: ClassVar[str] = "collocation"
    transcription: str = _field("auto", _choice("auto", "trapezoidal", "rk4", "radau"),
                                "auto (trapezoidal, or rk4 when the rates depend on the SOE), trapezoidal, rk4 or radau")
    degree: int = _field(3, _int_between(1, 5, "Radau degree"), "Radau degree, 1 to 5")
    schedule: object = _field(None, _anything, "the discrete controls per step (a dict or a Solution)", cli=False)
    warm_start: object = _field(None, _anything, "an earlier Solution to start from", cli=False)
    tol: float = _field(1e-10, _number(0.0, strict=True), "Ipopt's convergence tolerance")
    max_iter: int = _field(1000, _int_at_least(1), "Ipopt's iteration limit")
    ipopt_options: dict | None = _field(None, _dict_or_none, "further Ipopt options", cli=False)
    verbose: bool = _field(False, _bool(), "print Ipopt's iteration log")


def _grid_spec(v, name):
    if v is not None and not isinstance(v, dict):
        raise ParameterError(f"{name} must be a dict {{state: points or array of nodes}} or None, got {v!r}")


@dataclasses.dataclass(frozen=True)
class OcpDPOptions(Options):
    """Options of :func:`hevoc.ocp.dp.solve_dp` (what depends on the problem, the grid's state
    names and nodes, is checked by the method)."""

    method: ClassVar[str] = "dp"
    grid: dict | None = _field(None, _grid_spec, "DP (general model): {state: points or nodes}", cli=False)
    control_points: int | tuple = _field(101, _points, "candidate controls per gridded control (general model)")
    refine: int = _field(8, _int_at_least(1), "DP (general model): refinement of the innermost gridded control")
    refine_minima: int = _field(1, _int_at_least(1), "DP (general model): local minima along the lines of candidates "
                                "(one per combination of the other controls) refined, least first")
    refine_limits: bool = _field(False, _bool(), "DP (general model): refined positions include the coarse ones' "
                                 "one-sided limits")
    backend: str = _field("auto", _choice("auto", "split", "compiled", "numpy"),
                          "DP (general model): auto, split, compiled or numpy")
    threads: int = _field(1, _int_at_least(1), "DP (general model): numba threads of the candidate evaluation")
    quiet: bool | None = _field(None, _bool(optional=True), "True: no progress bar; False: always one; None: "
                                "where someone watches (hevoc.progress)", cli=False)


@dataclasses.dataclass(frozen=True)
class OcpPMPOptions(Options):
    """Options of :func:`hevoc.ocp.pmp.solve_pmp`."""

    method: ClassVar[str] = "pmp"
    control_points: int | tuple = _field(101, _points, "candidate controls per gridded control (general model)")
    refine_iterations: int = _field(30, _int_at_least(0), "PMP: golden-section iterations of the refinement")
    tol: float = _field(1e-10, _anything, "PMP (general model): relative tolerance of the terminal conditions")
    costate_guess: dict | None = _field(None, _state_map("co-state at t0"), "PMP: initial co-states to start from",
                                        cli=False)
    rollout: str = _field("auto", _choice("auto", "vectorised", "compiled", "tabulated"),
                          "PMP: auto, vectorised, compiled or tabulated")
    max_arcs: int = _field(50, _int_at_least(1), "PMP: most tangency arcs on the primary state's bounds")
    threads: int = _field(1, _int_at_least(1), "PMP: numba threads of the compiled rollouts")

    def __post_init__(self) -> None:
        super().__post_init__()
        if isinstance(self.tol, bool) or not isinstance(self.tol, numbers.Real) or not 0 < self.tol < 1e-2:
            raise ParameterError(f"tol must be a number in (0, 1e-2), got {self.tol!r}")


@dataclasses.dataclass(frozen=True)
class OcpECMSOptions(Options):
    """Options of :func:`hevoc.ocp.ecms.solve_ecms` and ``solve_iecms``."""

    method: ClassVar[str] = "ecms"
    costate_g: dict | None = _field(None, _state_map("g per unit"), "equivalence co-states", cli=False)
    control_points: int = _field(101, _int_at_least(2), "candidate controls per gridded control (general model)")


@dataclasses.dataclass(frozen=True)
class OcpIECMSOptions(OcpECMSOptions):
    method: ClassVar[str] = "iecms"


#: (kind of problem, method) -> options class
OPTIONS: dict = {
    ("series", "collocation"): CollocationOptions,
    ("series", "dp"): DPOptions,
    ("series", "pmp"): PMPOptions,
    ("series", "ecms"): ECMSOptions,
    ("series", "iecms"): IECMSOptions,
    ("series", "aecms"): AECMSOptions,
    ("series", "rule"): RuleOptions,
    ("series", "mpc"): MPCOptions,
    ("series", "sdp"): SDPOptions,
    ("ocp", "collocation"): OcpCollocationOptions,
    ("ocp", "dp"): OcpDPOptions,
    ("ocp", "pmp"): OcpPMPOptions,
    ("ocp", "ecms"): OcpECMSOptions,
    ("ocp", "iecms"): OcpIECMSOptions,
}


def takes(options_cls):
    """Decorate a method's function: its keyword options become ``options_cls`` (validated, defaults
    from the class, an unknown name rejected with the nearest valid one), and the Solution it
    returns records them (``solution.options``, ``scalars["options"]``). Before the method runs, a
    one-state problem's cost is probed (:meth:`hevoc.Problem.check_finite_cost`: a cost that is NaN
    for every control of a step is an error naming the step, not a method's failure)."""
    def decorate(fn):
        @functools.wraps(fn)
        def wrapper(problem, **kwargs):
            opts = options_cls.from_kwargs(kwargs)
            check = getattr(problem, "check_finite_cost", None)
            if check is not None:
                check()
            sol = fn(problem, **opts.kwargs())
            sol.options = opts
            sol.scalars["options"] = opts.to_dict()
            return sol

        wrapper.options_class = options_cls
        return wrapper
    return decorate


def options_for(kind: str, method: str):
    """The options class of ``method`` on a problem of ``kind`` (``"series"`` or ``"ocp"``)."""
    return OPTIONS[(kind, method)]


def _cli_type(f):
    """The command-line type of a field: its default's type, else the first of bool, int, float in
    its annotation (``bool | None`` -> bool); an int-or-tuple field takes an int."""
    if f.default is not None and not isinstance(f.default, tuple):
        return type(f.default)
    names = [t.strip() for t in str(f.type).split("|")]  # the annotation, as written
    for typ in (bool, int, float, str):
        if typ.__name__ in names:
            return typ
    return float


def cli_fields() -> dict:
    """Every command-line option field: ``{name: (type, help, metavar)}`` over all methods (a name
    several methods share is one flag; its help joins theirs)."""
    out: dict = {}
    for cls in OPTIONS.values():
        for f in dataclasses.fields(cls):
            if not f.metadata.get("cli", True):
                continue
            text = f.metadata.get("help", "")
            if f.name in out:
                typ, old, metavar = out[f.name]
                out[f.name] = (typ, old if text in old else f"{old}; {text}", metavar)
            else:
                out[f.name] = (_cli_type(f), text, f.metadata.get("metavar"))
    return out
