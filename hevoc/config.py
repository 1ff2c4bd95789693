"""Problems declared in TOML files (``problems/*.toml``).

A problem file has the tables ``[battery]`` or ``[ultracapacitor]`` (the storage),
``[genset]`` (an affine genset, or with ``g00_W``, ``g10`` and ``engine_power_max_W`` an
engine with shaft loads), ``[fuel]``, ``[vehicle]``, ``[traction]``, optional ``[prices]``
and ``[problem]``, and one
``[modes.<mode>]`` table per mode it supports (``cs``, ``cd``, ``free``) with
``zeta_min``, ``zeta_max``, ``zeta_initial`` (and for ``cd`` optionally
``zeta_full``). Every key is checked; an unknown one is rejected with the
nearest valid name. Every value is checked at the boundary, before any model is built, against
its type and physical range (:data:`_SPEC`): a boolean is not a number, nor is a string (one with
a unit, ``"1500 kg"``, is told to give the number alone, in the unit of the key's name), heating
values, densities, capacities and masses are positive, efficiencies in (0, 1], SOE values in
[0, 1], magnitudes between 1e-15 and 1e15; a file that is not UTF-8, a folder, a missing file:
each mistake is one line (:class:`~hevoc.errors.ParameterError`) naming the file, the table, the
key, the value and what is valid.

Examples
--------
>>> import hevoc
>>> p = hevoc.load_problem("ecocar_phev", cycle=["udds", "hwfet"], mode="cd")
>>> p.n_steps, p.zeta_initial
(2134, 0.9)
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import math
import numbers
import pathlib
import re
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


# -- the type and range of every value of a problem file ----------------------------------------
@dataclasses.dataclass(frozen=True)
class _Number:
    """A real number (``integer``: a whole one) in the range given by ``lo``/``hi`` (open or closed)."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    integer: bool = False
    note: str = ""

    def valid(self, x: float) -> bool:
        if self.lo is not None and (x <= self.lo if self.lo_open else x < self.lo):
            return False
        if self.hi is not None and (x >= self.hi if self.hi_open else x > self.hi):
            return False
        return True

    def describe(self, unit: str | None = None) -> str:
        if self.lo is not None and self.hi is not None:
            rng = f"in {'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}{')' if self.hi_open else ']'}"
        elif self.lo is not None:
            rng = f"{'>' if self.lo_open else '>='} {self.lo:g}"
        elif self.hi is not None:
            rng = f"{'<' if self.hi_open else '<='} {self.hi:g}"
        else:
            rng = "finite"
        return (f"{'an integer' if self.integer else 'a number'} {rng}" + (f", in {unit}" if unit else "")
                + (f" ({self.note})" if self.note else ""))


@dataclasses.dataclass(frozen=True)
class _List:
    """A list of at least ``min_len`` numbers, each valid for ``item``."""

    item: _Number
    min_len: int = 2

    def describe(self, unit: str | None = None) -> str:
        return f"a list of at least {self.min_len} numbers, each {self.item.describe(unit).removeprefix('a number ')}"


class _Text:
    """A string."""

    @staticmethod
    def describe(unit: str | None = None) -> str:
        return "a string in quotes"


#: the magnitudes a value of a problem file may have (beside 0), in the units of its key: wider than
#: any vehicle's (a 1e-4 g/J fuel slope, a 1e8 J pack), narrower than what overflows the model's arithmetic
_MAGNITUDE = (1e-15, 1e15)
_POS = _Number(lo=0, lo_open=True)
_TEMPERATURE = _Number(lo=0, hi=1e4, lo_open=True)
_NONNEG = _Number(lo=0)
_ANY = _Number()
_SOE = _Number(lo=0, hi=1)
_COUNT = _Number(lo=1, integer=True)
_DISCHARGE = _Number(lo=0, lo_open=True, note="the discharge limit: currents are positive when discharging")
_CHARGE = _Number(hi=0, hi_open=True, note="the charge limit: currents are positive when discharging")
#: every key of a problem file: its type and physical range (the components check the relations
#: between keys, e.g. power_max_W > power_min_W, and the messages say which file they come from)
_SPEC = {
    "": {"name": _Text(), "description": _Text()},
    "battery": {"cells_series": _COUNT, "strings_parallel": _COUNT, "cell_voltage_V": _POS,
                "cell_capacity_Ah": _POS, "cell_resistance_ohm": _NONNEG, "current_max_A": _DISCHARGE,
                "current_min_A": _CHARGE, "energy_J": _POS, "voc_table_soe": _List(_SOE),
                "voc_table_cell_V": _List(_POS)},
    "ultracapacitor": {"capacitance_F": _POS, "voltage_max_V": _POS, "voltage_min_V": _NONNEG,
                       "resistance_ohm": _NONNEG, "current_max_A": _DISCHARGE, "current_min_A": _CHARGE,
                       "terminal_voltage_min_V": _NONNEG, "terminal_voltage_max_V": _POS},
    "genset": {"m0_gps": _NONNEG, "m1_gpJ": _POS, "power_min_W": _NONNEG, "power_max_W": _POS,
               "g00_W": _NONNEG, "g10": _Number(lo=1, note="shaft power per electric power: a generator has losses"), "engine_power_max_W": _POS},
    "fuel": {"name": _Text(), "lhv_Jpkg": _POS, "density_kgpL": _POS},
    "prices": {"electricity_usd_per_kWh": _POS, "fuel_usd_per_L": _POS},
    "vehicle": {"mass_kg": _POS, "drag_area_m2": _NONNEG, "rolling_coefficient": _NONNEG,
                "air_density_kgpm3": _POS, "gravity_mps2": _POS},
    "traction": {"efficiency": _Number(lo=0, hi=1, lo_open=True), "power_max_W": _POS, "accessory_power_W": _NONNEG},
    "thermal": {"heat_capacity_JpK": _POS, "conductance_WpK": _NONNEG, "ambient_K": _TEMPERATURE,
                "activation_K": _ANY, "reference_K": _TEMPERATURE},
    "problem": {"soe_correction_eps": _POS},
    "modes": {"zeta_min": _SOE, "zeta_max": _SOE, "zeta_initial": _SOE, "zeta_full": _SOE,
              "temperature_initial_K": _TEMPERATURE, "temperature_max_K": _TEMPERATURE,
              "temperature_min_K": _TEMPERATURE},
}
#: the unit a key's name ends with (SI unless the name says otherwise)
_UNITS = (("_usd_per_kWh", "USD/kWh"), ("_usd_per_L", "USD/L"), ("_Jpkg", "J/kg"), ("_kgpL", "kg/L"),
          ("_kgpm3", "kg/m^3"), ("_mps2", "m/s^2"), ("_JpK", "J/K"), ("_WpK", "W/K"), ("_gpJ", "g/J"),
          ("_gps", "g/s"), ("_ohm", "ohm"), ("_Ah", "Ah"), ("_m2", "m^2"), ("_kg", "kg"), ("_J", "J"),
          ("_W", "W"), ("_V", "V"), ("_A", "A"), ("_F", "F"), ("_K", "K"))
_NUMBER_WITH_UNIT = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(.*?)\s*$")


def unit_of(key: str) -> str | None:
    """The unit a key's name gives (``mass_kg`` -> ``kg``), None for a dimensionless key."""
    for suffix, unit in _UNITS:
        if key.endswith(suffix):
            return unit
    return None


def _shown(value) -> str:
    """A value as it reads in TOML."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, dict):
        return "{...}"
    if isinstance(value, (datetime.date, datetime.time)):
        return value.isoformat()
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _what(value) -> str:
    """What a value of the wrong type is, for a message."""
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, (list, tuple)):
        return "a list"
    if isinstance(value, (datetime.date, datetime.time)):
        return "a date or time"
    if isinstance(value, numbers.Number):
        return "a number"
    return f"a {type(value).__name__}"


def _is_number(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and type(value).__name__ != "bool_"


def _bad(where: str, key: str, value, problem: str, valid: str) -> ParameterError:
    return ParameterError(f"{where} {key} = {_shown(value)}: {problem}; valid: {valid}")


def _checked_number(value, spec: _Number, where: str, key: str, valid: str):
    unit = unit_of(key)
    if isinstance(value, str):
        m = _NUMBER_WITH_UNIT.match(value)
        if m and not m.group(2):
            hint = f"write the number without quotes: {key} = {m.group(1)}"
        elif m and unit and m.group(2).replace(" ", "").lower() == unit.replace("^", "").lower().replace(" ", ""):
            hint = f"write the number alone, the unit is in the key's name: {key} = {m.group(1)}"
        elif m:
            hint = (f"write the number alone, in {unit} (the unit in the key's name)" if unit
                    else "write the number alone (this key has no unit)")
        else:
            hint = f"give {valid}"
        raise ParameterError(f"{where} {key} = {_shown(value)}: a string, not a number; {hint}")
    if not _is_number(value):
        raise _bad(where, key, value, f"{_what(value)}, not a number", valid)
    x = float(value)
    if not math.isfinite(x):
        raise _bad(where, key, value, "not finite", valid)
    if x != 0 and not _MAGNITUDE[0] <= abs(x) <= _MAGNITUDE[1]:
        raise _bad(where, key, value, "an implausible magnitude (a unit mistake?)",
                   f"{valid}, of magnitude {_MAGNITUDE[0]:g} to {_MAGNITUDE[1]:g} (or 0)")
    if spec.integer and not x.is_integer():
        raise _bad(where, key, value, "not a whole number", valid)
    if not spec.valid(x):
        raise _bad(where, key, value, "out of range", valid)
    return int(x) if spec.integer else value


def check_value(value, spec, where: str, key: str):
    """``value`` if it has the type and range ``spec`` says, else a one-line
    :class:`~hevoc.errors.ParameterError` naming ``where`` (file and table), the key, the value and
    what is valid (a string with a unit, e.g. ``"1500 kg"``, is told to give the number alone)."""
    unit = unit_of(key)
    valid = spec.describe(unit)
    if isinstance(spec, _Text):
        if not isinstance(value, str):
            raise _bad(where, key, value, f"{_what(value)}, not a string", valid)
        return value
    if isinstance(spec, _List):
        if not isinstance(value, (list, tuple)):
            raise _bad(where, key, value, f"{_what(value)}, not a list", valid)
        if len(value) < spec.min_len:
            raise _bad(where, key, value, f"{len(value)} value(s)", valid)
        return [_checked_number(v, spec.item, where, f"{key}[{i}]", valid) for i, v in enumerate(value)]
    return _checked_number(value, spec, where, key, valid)


def _check_table(data, section: str, spec_name: str, where: str) -> dict:
    """The table ``data[section]`` with every value checked against :data:`_SPEC` (unknown keys
    are rejected before)."""
    table = data[section] if section else {k: v for k, v in data.items() if k in _SPEC[""]}
    spec = _SPEC[spec_name]
    return {k: (check_value(v, spec[k], where, k) if k in spec else v) for k, v in table.items()}


def problem_path(name_or_path: str | pathlib.Path) -> pathlib.Path:
    """Resolve a problem name (``ecocar_phev``) or a path to its TOML file: a path as given, else
    ``problems/<name>.toml`` in the working folder, else the problems shipped in the package
    (``hevoc/data/problems``, found from any folder)."""
    text = str(name_or_path)
    path = pathlib.Path(text)
    if path.suffix == ".toml" and path.exists():
        if not path.is_file():
            raise ParameterError(f"problem file '{text}' is a folder (or not a regular file), not a TOML file")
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


def parse_toml(path) -> dict:
    """The parsed TOML file ``path``; a folder, an unreadable file, text that is not UTF-8 or not
    TOML: a one-line ParameterError."""
    try:
        raw = path.read_bytes()
    except IsADirectoryError:
        raise ParameterError(f"problem file '{path}' is a folder, not a TOML file") from None
    except OSError as exc:
        raise ParameterError(f"problem file '{path}' cannot be read: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise ParameterError(f"{path}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at line {line}); "
                             "a TOML file must be saved as UTF-8") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path}: not valid TOML: {' '.join(str(exc).split())}") from None


def read_problem_file(name_or_path) -> dict:
    """Read and check the keys of a problem TOML file; returns the parsed dict."""
    path = problem_path(name_or_path)
    return _checked_problem_data(parse_toml(path), path)


def section_keys(data: dict) -> dict[str, tuple[str, ...]]:
    """The keys each table of the parsed series-hybrid problem file ``data`` may hold.

    Keyed by table (``"battery"``, ``"genset"``, ..., ``"modes.cs"``): the storage table the file has
    (``battery`` or ``ultracapacitor``; both when it has neither), ``thermal`` when it has one, and
    every table the file may add (``prices``, ``problem``, each mode). The fields of the component
    each table builds (:class:`~hevoc.components.Battery`, ...), so a key is valid exactly where the
    model takes it.

    Examples
    --------
    >>> from hevoc.config import read_problem_file, section_keys
    >>> keys = section_keys(read_problem_file("ecocar_phev"))
    >>> "ultracapacitor" in keys, keys["modes.cd"]
    (False, ('zeta_min', 'zeta_max', 'zeta_initial', 'zeta_full'))
    """
    keys = {}
    storage = [k for k in ("battery", "ultracapacitor") if k in data] or ["battery", "ultracapacitor"]
    for section in storage:
        keys[section] = tuple(_fields(Battery if section == "battery" else Ultracapacitor))
    keys["genset"] = tuple(sorted(set(_fields(AffineGenset)) | set(_fields(ShaftGenset))))
    keys["fuel"] = _FUEL_KEYS
    keys["vehicle"] = tuple(_fields(Vehicle))
    keys["traction"] = tuple(_fields(Traction))
    keys["prices"] = tuple(_fields(Prices))
    keys["problem"] = _PROBLEM_KEYS
    if "thermal" in data:
        from .components.thermal import PackThermal

        keys["thermal"] = tuple(_fields(PackThermal))
    mode_keys = _MODE_KEYS + (_THERMAL_MODE_KEYS if "thermal" in data else ())
    keys.update({f"modes.{mode}": mode_keys for mode in MODES})
    return keys


def value_spec(section: str, key: str):
    """The type and range a value of ``[section] key`` must have (``section`` ``"modes.cs"`` for a
    mode's table), or None for a key with no range of its own (a name)."""
    return _SPEC.get("modes" if section.startswith("modes.") else section, {}).get(key)


def _checked_problem_data(data: dict, path) -> dict:
    """``data`` (a parsed series-hybrid problem file at ``path``) with its keys checked."""
    where = str(path)
    reject_unknown(data.keys(), _SECTIONS, f"{where} (top level)")
    for section in _SECTIONS:
        if section in data and section not in ("name", "description") and not isinstance(data[section], dict):
            raise ParameterError(f"{where}: '{section}' must be a table ([{section}]), got {_what(data[section])}")
    for mode, table in data.get("modes", {}).items():
        if not isinstance(table, dict):
            raise ParameterError(f"{where}: 'modes.{mode}' must be a table ([modes.{mode}]), got {_what(table)}")
    storage = [k for k in ("battery", "ultracapacitor") if k in data]
    if len(storage) != 1:
        raise ParameterError(
            f"{where}: give exactly one storage table, [battery] or [ultracapacitor]; found "
            f"{', '.join(f'[{k}]' for k in storage) or 'neither'}"
        )
    for section in ("genset", "fuel", "vehicle", "traction"):
        if section not in data:
            raise ParameterError(f"{where}: missing table [{section}]")
    keys = section_keys(data)
    for section in ("battery", "ultracapacitor", "genset", "fuel", "vehicle", "traction", "prices", "problem",
                    "thermal"):
        if section in data:
            reject_unknown(data[section], keys[section], f"{where} [{section}]")
    modes = data.get("modes", {})
    reject_unknown(modes, MODES, f"{where} [modes]")
    for mode, table in modes.items():
        reject_unknown(table, keys[f"modes.{mode}"], f"{where} [modes.{mode}]")
    if "thermal" in data:
        if "battery" not in data:
            raise ParameterError(f"{where}: [thermal] needs a [battery] (the pack whose temperature it models)")
    for key in ("lhv_Jpkg", "density_kgpL"):
        if key not in data["fuel"]:
            raise ParameterError(f"{where}: [fuel] needs {key}")
    # every value: its type and physical range
    data.update(_check_table(data, "", "", f"{where} (top level)"))
    for section in ("battery", "ultracapacitor", "genset", "fuel", "prices", "vehicle", "traction", "thermal",
                    "problem"):
        if section in data:
            data[section] = _check_table(data, section, section, f"{where} [{section}]")
    data["modes"] = {mode: _check_table(modes, mode, "modes", f"{where} [modes.{mode}]") for mode in modes}
    data["_path"] = str(path)
    return data


def _build(cls, table: dict, where: str):
    try:
        return cls(**table)
    except TypeError as exc:
        raise ParameterError(f"{where}: {exc}") from None
    except ParameterError as exc:  # a relation between keys (e.g. power_max_W <= power_min_W): say which file
        raise ParameterError(f"{where}: {exc}") from None


def build_model(data: dict) -> SeriesHybrid:
    """The :class:`SeriesHybrid` of a parsed problem file."""
    where = data.get("_path", "problem")
    data = dict(data)
    for section in ("battery", "ultracapacitor", "genset", "fuel", "vehicle", "traction"):
        if section in data:  # checked again: the dict may have been changed since it was read
            data[section] = _check_table(data, section, section, f"{where} [{section}]")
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


def _parallel_problem(data, path, cycle, mode, formulation, overrides):
    """The OCP of a parsed problem file of ``kind = "parallel"`` (the P2 parallel hybrid, built by
    :func:`hevoc.ocp.parallel.problem_from_file`)."""
    from .ocp.parallel import problem_from_file

    return problem_from_file(data, str(path), cycle=cycle, mode=mode, formulation=formulation, **overrides)


def load_problem(
    name_or_path,
    cycle: str | Sequence | _cycles.Cycle = "udds",
    mode: str = "cs",
    formulation=None,
    cap_power: bool = False,
    params=None,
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
    params : mapping, optional
        Parameters of the file to change, by dotted name: ``{"battery.energy_J": 30e6,
        "genset.power_max_W": 50e3}`` (see :mod:`hevoc.params`; ``hevoc params NAME`` lists them).
        Names and values are checked as the file's own.
    **overrides
        ``zeta_min``, ``zeta_max``, ``zeta_initial``, ``zeta_full``, ``soe_correction_eps``; for a
        file with a pack temperature also ``temperature_initial_K``, ``temperature_max_K``,
        ``temperature_min_K``.

    Returns
    -------
    Problem, or :class:`hevoc.ocp.OCP` for a file whose model goes beyond the one-state series
    hybrid (a ``[thermal]`` table: states ``zeta`` and ``T_K``). Its ``provenance``
    (:class:`~hevoc.params.Provenance`) records these arguments: ``problem.with_params(...)``
    builds it again with parameters changed.
    """
    from .params import Provenance, apply_params

    path = problem_path(name_or_path)
    data = apply_params(parse_toml(path), params)  # read once: its kind picks the model
    problem = _problem_of(data, path, cycle, mode, formulation, cap_power, overrides)
    problem.provenance = Provenance(str(path), cycle, mode, formulation, cap_power, dict(overrides),
                                    dict(params or {}))
    return problem


def _problem_of(data, path, cycle, mode, formulation, cap_power, overrides):
    """The problem of the parsed (and changed) file ``data``: :func:`load_problem` without its record."""
    if data.get("kind") == "parallel":
        if cap_power:
            raise ParameterError(f"{path}: cap_power is not available for the parallel hybrid (its demand is met "
                                 "or the step is infeasible)")
        return _parallel_problem(data, path, cycle, mode, formulation, overrides)
    check_choice(mode, MODES, "mode")
    data = _checked_problem_data(data, path)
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
        spec = _SPEC["problem" if key in _PROBLEM_KEYS else "modes"][key]
        (problem_opts if key in _PROBLEM_KEYS else soe)[key] = check_value(value, spec, "load_problem:", key)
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
    with _arithmetic(where):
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
    with _arithmetic(where):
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


@contextlib.contextmanager
def _arithmetic(where: str):
    """Values each within range whose combination overflows the model's arithmetic: one line."""
    try:
        yield
    except (OverflowError, ZeroDivisionError, FloatingPointError) as exc:
        raise ParameterError(f"{where}: the model's arithmetic fails with these values ({type(exc).__name__}: "
                             f"{exc}); check their magnitudes and units") from None


def _thermal_problem(data, powertrain, cycle, mode, formulation, soe, problem_opts, cap_power, name):
    """The EcoCAR-like series hybrid with a pack temperature as an :class:`hevoc.ocp.OCP`."""
    from .components.thermal import PackThermal
    from .formulations import ChargeSustaining, CustomCost, PlugIn, PlugInDollars, SoeCorrected
    from .ocp import OCP, series_hybrid_model, storage_power_limits_W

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
    # the pack only gains heat (R I^2 >= 0): it never cools below the lower of its start and the ambient
    T_floor = max(T_lo, min(T0, thermal.ambient_K))
    limits = storage_power_limits_W(powertrain, thermal, zeta_range=(zmin, zmax), temperature_range_K=(T_floor, T_hi))
    model = series_hybrid_model(powertrain, thermal, running_cost=lambda s: formulation.running_cost(s, view),
                                name=data.get("name", "thermal"), cost_unit=formulation.cost_unit, cap_power=cap_power,
                                power_limits_W=limits)
    terminal = (lambda xf: formulation.terminal_cost(xf.zeta, view))
    final = "fixed" if formulation.final_soe == "fixed" else "free"
    corr = float(view.soe_correction_g(0.0) - view.soe_correction_g(1.0))
    return OCP(model, cycle, initial={"zeta": z0, "T_K": T0}, final={"zeta": final, "T_K": "free"},
               bounds={"zeta": (zmin, zmax), "T_K": (T_lo, T_hi)}, terminal_cost=terminal, mode=mode, name=name,
               soe_correction_gpu=corr, grams_per_unit=formulation.grams_per_unit(view))
