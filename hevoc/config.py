"""Problems declared in TOML files (``problems/*.toml``).

A problem file has the tables ``[battery]`` or ``[ultracapacitor]`` (the storage),
``[genset]`` (an affine genset, or with ``g00_W``, ``g10`` and ``engine_power_max_W`` an
engine with shaft loads), ``[fuel]``, ``[vehicle]``, ``[traction]``, optional ``[prices]``
and ``[problem]``, and one
``[modes.<mode>]`` table per mode it supports (``cs``, ``cd``, ``free``) with
``zeta_min``, ``zeta_max``, ``zeta_initial`` (and for ``cd`` optionally
``zeta_full``). Every key is checked; an unknown one is rejected with the
nearest valid name.

Examples
--------
>>> import hevoc
>>> p = hevoc.load_problem("ecocar_phev", cycle=["udds", "hwfet"], mode="cd")
>>> p.n_steps, p.zeta_initial
(2134, 0.9)
"""

from __future__ import annotations

import dataclasses
import pathlib
import tomllib
import types
from collections.abc import Sequence

from . import cycles as _cycles
from ._checks import check_choice, finite, nearest, positive, reject_unknown
from .components import AffineGenset, Battery, ShaftGenset, Traction, Ultracapacitor, Vehicle
from .errors import ParameterError
from .formulations import ChargeSustaining, PlugIn, Prices, SoeCorrected
from .powertrain import SeriesHybrid
from .problem import Problem, soe_correction_g

__all__ = ["load_problem", "read_problem_file", "problem_path", "MODES"]

MODES = ("cs", "cd", "free")
#: the problem files shipped in the package (``problems/`` at the top of the repository links here)
PACKAGE_PROBLEMS = pathlib.Path(__file__).resolve().parent / "data" / "problems"
_SECTIONS = ("name", "description", "battery", "ultracapacitor", "genset", "fuel", "prices", "vehicle",
             "traction", "thermal", "problem", "modes")
_FUEL_KEYS = ("name", "lhv_Jpkg", "density_kgpL")
_PROBLEM_KEYS = ("soe_correction_eps",)
_MODE_KEYS = ("zeta_min", "zeta_max", "zeta_initial", "zeta_full")
#: mode keys of a problem with a pack temperature ([thermal])
_THERMAL_MODE_KEYS = ("temperature_initial_K", "temperature_max_K", "temperature_min_K")


def _fields(cls) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]


def problem_path(name_or_path: str | pathlib.Path) -> pathlib.Path:
    """Resolve a problem name (``ecocar_phev``) or a path to its TOML file: a path as given, else
    ``problems/<name>.toml`` in the working folder, else the problems shipped in the package
    (``hevoc/data/problems``, found from any folder)."""
    text = str(name_or_path)
    path = pathlib.Path(text)
    if path.suffix == ".toml" and path.exists():
        return path
    for folder in (pathlib.Path.cwd() / "problems", PACKAGE_PROBLEMS):
        candidate = folder / (text if text.endswith(".toml") else f"{text}.toml")
        if candidate.is_file():
            return candidate
    known = sorted(p.stem for p in PACKAGE_PROBLEMS.glob("*.toml"))
    raise ParameterError(
        f"problem file '{text}' not found{nearest(path.stem, known)}; known problems: "
        f"{', '.join(known) or 'none'}, or give the path of a .toml file"
    )


def read_problem_file(name_or_path) -> dict:
    """Read and check the keys of a problem TOML file; returns the parsed dict."""
    path = problem_path(name_or_path)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path}: not valid TOML: {exc}") from None
    where = str(path)
    reject_unknown(data.keys(), _SECTIONS, f"{where} (top level)")
    storage = [k for k in ("battery", "ultracapacitor") if k in data]
    if len(storage) != 1:
        raise ParameterError(
            f"{where}: give exactly one storage table, [battery] or [ultracapacitor]; found "
            f"{', '.join(f'[{k}]' for k in storage) or 'neither'}"
        )
    for section in ("genset", "fuel", "vehicle", "traction"):
        if section not in data:
            raise ParameterError(f"{where}: missing table [{section}]")
    if "battery" in data:
        reject_unknown(data["battery"], _fields(Battery), f"{where} [battery]")
    else:
        reject_unknown(data["ultracapacitor"], _fields(Ultracapacitor), f"{where} [ultracapacitor]")
    reject_unknown(data["genset"], sorted(set(_fields(AffineGenset)) | set(_fields(ShaftGenset))), f"{where} [genset]")
    reject_unknown(data["fuel"], _FUEL_KEYS, f"{where} [fuel]")
    reject_unknown(data["vehicle"], _fields(Vehicle), f"{where} [vehicle]")
    reject_unknown(data["traction"], _fields(Traction), f"{where} [traction]")
    reject_unknown(data.get("prices", {}), _fields(Prices), f"{where} [prices]")
    reject_unknown(data.get("problem", {}), _PROBLEM_KEYS, f"{where} [problem]")
    modes = data.get("modes", {})
    reject_unknown(modes, MODES, f"{where} [modes]")
    mode_keys = _MODE_KEYS + (_THERMAL_MODE_KEYS if "thermal" in data else ())
    for mode, table in modes.items():
        reject_unknown(table, mode_keys, f"{where} [modes.{mode}]")
    if "thermal" in data:
        from .components.thermal import PackThermal

        reject_unknown(data["thermal"], _fields(PackThermal), f"{where} [thermal]")
        if "battery" not in data:
            raise ParameterError(f"{where}: [thermal] needs a [battery] (the pack whose temperature it models)")
    for key in ("lhv_Jpkg", "density_kgpL"):
        if key not in data["fuel"]:
            raise ParameterError(f"{where}: [fuel] needs {key}")
    data["_path"] = str(path)
    return data


def _build(cls, table: dict, where: str):
    try:
        return cls(**table)
    except TypeError as exc:
        raise ParameterError(f"{where}: {exc}") from None


def build_model(data: dict) -> SeriesHybrid:
    """The :class:`SeriesHybrid` of a parsed problem file."""
    where = data.get("_path", "problem")
    if "battery" in data:
        battery = dict(data["battery"])
        for key in ("voc_table_soe", "voc_table_cell_V"):
            if key in battery:
                battery[key] = tuple(battery[key])
        ress = _build(Battery, battery, f"{where} [battery]")
    else:
        ress = _build(Ultracapacitor, data["ultracapacitor"], f"{where} [ultracapacitor]")
    shaft_only = set(_fields(ShaftGenset)) - set(_fields(AffineGenset))
    gen_cls = ShaftGenset if shaft_only & set(data["genset"]) else AffineGenset
    return SeriesHybrid(
        ress=ress,
        genset=_build(gen_cls, data["genset"], f"{where} [genset]"),
        vehicle=_build(Vehicle, data["vehicle"], f"{where} [vehicle]"),
        traction=_build(Traction, data["traction"], f"{where} [traction]"),
        fuel_lhv_Jpkg=float(data["fuel"]["lhv_Jpkg"]),
        fuel_density_kgpL=float(data["fuel"]["density_kgpL"]),
    )


def _parallel_problem(name_or_path, cycle, mode, formulation, overrides):
    """The OCP of a problem file of ``kind = "parallel"`` (the P2 parallel hybrid, built by
    :func:`hevoc.ocp.parallel.problem_from_file`), or None for any other file."""
    path = problem_path(name_or_path)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError:
        return None  # read_problem_file reports it
    if data.get("kind") != "parallel":
        return None
    from .ocp.parallel import problem_from_file

    return problem_from_file(data, str(path), cycle=cycle, mode=mode, formulation=formulation, **overrides)


def load_problem(
    name_or_path,
    cycle: str | Sequence | _cycles.Cycle = "udds",
    mode: str = "cs",
    formulation=None,
    cap_power: bool = False,
    **overrides,
) -> Problem:
    """Build a :class:`Problem` from a problem file.

    Parameters
    ----------
    name_or_path : str or path
        ``"ecocar_phev"`` or a path to a ``.toml`` file.
    cycle : str, Cycle, or sequence of them
        A built-in cycle name, a CSV path, a :class:`~hevoc.cycles.Cycle`, or several
        (joined into a composite).
    mode : {"cs", "cd", "free"}
        Charge-sustaining, plug-in (charge-depleting), or free final SOE with the SOE
        correction; picks the file's ``[modes.<mode>]`` SOE bounds.
    formulation : Formulation, optional
        Your own formulation (e.g. a :class:`~hevoc.formulations.CustomCost`); the SOE
        bounds still come from ``mode``.
    cap_power : bool
        Cap infeasible power requests instead of raising.
    **overrides
        ``zeta_min``, ``zeta_max``, ``zeta_initial``, ``zeta_full``, ``soe_correction_eps``; for a
        file with a pack temperature also ``temperature_initial_K``, ``temperature_max_K``,
        ``temperature_min_K``.

    Returns
    -------
    Problem, or :class:`hevoc.ocp.OCP` for a file whose model goes beyond the one-state series
    hybrid (a ``[thermal]`` table: states ``zeta`` and ``T_K``).
    """
    if (parallel := _parallel_problem(name_or_path, cycle, mode, formulation, overrides)) is not None:
        return parallel
    check_choice(mode, MODES, "mode")
    data = read_problem_file(name_or_path)
    thermal = "thermal" in data
    reject_unknown(overrides, _MODE_KEYS + _PROBLEM_KEYS + (_THERMAL_MODE_KEYS if thermal else ()),
                   "load_problem overrides")
    where = data["_path"]
    if mode not in data.get("modes", {}):
        raise ParameterError(
            f"{where} has no [modes.{mode}] table; modes it declares: "
            f"{', '.join(data.get('modes', {})) or 'none'}"
        )
    soe = dict(data["modes"][mode])
    problem_opts = dict(data.get("problem", {}))
    for key, value in overrides.items():
        (problem_opts if key in _PROBLEM_KEYS else soe)[key] = value
    for key in ("zeta_min", "zeta_max", "zeta_initial"):
        if key not in soe:
            raise ParameterError(f"{where} [modes.{mode}] needs {key}")
    if "zeta_full" in soe:
        if mode != "cd" and formulation is None:
            raise ParameterError(
                f"zeta_full (the SOE after recharging) belongs to the plug-in cost of mode 'cd'; "
                f"mode '{mode}' has no use for it"
            )
        zf = finite(soe["zeta_full"], "zeta_full")
        if not 0 <= zf <= 1:
            raise ParameterError(f"zeta_full must lie in [0, 1], got {soe['zeta_full']!r}")
    model = build_model(data)
    if formulation is None:
        if mode == "cs":
            formulation = ChargeSustaining()
        elif mode == "cd":
            if "prices" not in data:
                raise ParameterError(f"{where}: mode 'cd' needs a [prices] table")
            formulation = PlugIn(_build(Prices, data["prices"], f"{where} [prices]"), soe.get("zeta_full"))
        else:
            formulation = SoeCorrected()
    elif "zeta_full" in soe:
        if getattr(formulation, "zeta_full", "n/a") == "n/a":
            raise ParameterError(
                f"zeta_full was given but the formulation {formulation!r} takes no zeta_full"
            )
        formulation = dataclasses.replace(formulation, zeta_full=soe["zeta_full"])
    if isinstance(cycle, _cycles.Cycle):
        cyc = cycle
    elif isinstance(cycle, (str, pathlib.Path)):
        cyc = _cycles.load(cycle)
    else:
        parts = [c if isinstance(c, _cycles.Cycle) else _cycles.load(c) for c in cycle]
        cyc = parts[0] if len(parts) == 1 else _cycles.concatenate(parts)
    name = f"{data.get('name', pathlib.Path(where).stem)}:{cyc.name}:{mode}"
    if thermal:
        return _thermal_problem(data, model, cyc, mode, formulation, soe, problem_opts, cap_power, name)
    return Problem(
        model,
        cyc,
        formulation,
        zeta_min=soe["zeta_min"],
        zeta_max=soe["zeta_max"],
        zeta_initial=soe["zeta_initial"],
        cap_power=cap_power,
        soe_correction_eps=problem_opts.get("soe_correction_eps", 1.0),
        name=name,
    )


def _thermal_problem(data, powertrain, cycle, mode, formulation, soe, problem_opts, cap_power, name):
    """The EcoCAR-like series hybrid with a pack temperature as an :class:`hevoc.ocp.OCP`."""
    from .components.thermal import PackThermal
    from .formulations import ChargeSustaining, CustomCost, PlugIn, PlugInDollars, SoeCorrected
    from .ocp import OCP, series_hybrid_model

    where = data["_path"]
    thermal = _build(PackThermal, data["thermal"], f"{where} [thermal]")
    for key in ("temperature_initial_K", "temperature_max_K"):
        if key not in soe:
            raise ParameterError(f"{where} [modes.{mode}] needs {key}")
    T0 = finite(soe["temperature_initial_K"], "temperature_initial_K")
    T_hi = finite(soe["temperature_max_K"], "temperature_max_K")
    T_lo = finite(soe.get("temperature_min_K", 200.0), "temperature_min_K")
    zmin, zmax, z0 = (finite(soe[k], k) for k in ("zeta_min", "zeta_max", "zeta_initial"))
    if not T_lo <= T0 <= T_hi:
        raise ParameterError(f"temperature_initial_K = {T0} lies outside [{T_lo}, {T_hi}] K")
    eps_bar = positive(problem_opts.get("soe_correction_eps", 1.0), "soe_correction_eps")
    # the formulation's own running and terminal costs, on a view of the problem with what they read
    # (no second copy of the plug-in price or of the SOE correction)
    view = types.SimpleNamespace(
        zeta_initial=z0, zeta_min=zmin, zeta_max=zmax, model=powertrain, soe_correction_eps=eps_bar,
        soe_correction_g=lambda zf: soe_correction_g(powertrain, z0, zf, eps_bar))
    if not isinstance(formulation, (ChargeSustaining, PlugIn, PlugInDollars, SoeCorrected, CustomCost)):
        raise ParameterError(
            f"{where}: a model with a pack temperature takes the formulations ChargeSustaining, PlugIn, PlugInDollars, "
            f"SoeCorrected or CustomCost, got {type(formulation).__name__}")
    model = series_hybrid_model(powertrain, thermal, running_cost=lambda s: formulation.running_cost(s, view),
                                name=data.get("name", "thermal"), cost_unit=formulation.cost_unit, cap_power=cap_power)
    terminal = (lambda xf: formulation.terminal_cost(xf.zeta, view))
    final = "fixed" if formulation.final_soe == "fixed" else "free"
    corr = float(view.soe_correction_g(0.0) - view.soe_correction_g(1.0))
    return OCP(model, cycle, initial={"zeta": z0, "T_K": T0}, final={"zeta": final, "T_K": "free"},
               bounds={"zeta": (zmin, zmax), "T_K": (T_lo, T_hi)}, terminal_cost=terminal, mode=mode, name=name,
               soe_correction_gpu=corr, grams_per_unit=formulation.grams_per_unit(view))
