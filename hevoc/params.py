"""Model parameters by dotted name: change them from Python or the command line, list them with
their units and sources.

A parameter is a key of a problem file, named by its table: ``battery.energy_J``,
``genset.power_max_W``, ``vehicle.mass_kg``, ``modes.cs.zeta_min``. :func:`hevoc.load_problem`
takes ``params={"battery.energy_J": 30e6}``, :meth:`hevoc.Problem.with_params` returns a copy of a
problem with some changed (same name, same cycle and mode, its provenance saying what changed), the
CLI takes ``--set battery.energy_J=30e6`` (repeatable) and ``hevoc params PROBLEM`` lists every
parameter with its value, unit and source (the comment the file gives it, or the component's
default).

Every name is checked (an unknown one is refused with the nearest valid name) and every value
against the same type and range as a value of the file, before any model is built.

Examples
--------
>>> import hevoc
>>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs", params={"battery.energy_J": 30e6})
>>> p.model.ress.energy_J, p.name
(30000000.0, 'ecocar_phev:udds:cs')
>>> q = p.with_params({"vehicle.mass_kg": 2100.0})
>>> q.model.vehicle.mass_kg, q.model.ress.energy_J, q.provenance.params["vehicle.mass_kg"]
(2100.0, 30000000.0, 2100.0)
>>> table = hevoc.parameters("ecocar_phev")
>>> table.set_index("key").loc["battery.energy_J", ["value", "unit", "source"]].tolist()
[24800000.0, 'J', 'seed Table 4.5 total battery energy E_batt']
"""

from __future__ import annotations

import copy
import dataclasses
import pathlib
import re
import tomllib
from collections.abc import Mapping

from ._checks import nearest
from .errors import ParameterError, UnknownKeyError

__all__ = ["Provenance", "apply_params", "check_name", "parameters", "parse_assignment", "table_keys", "with_params"]


@dataclasses.dataclass(frozen=True)
class Provenance:
    """Where a problem came from: enough to build it again with some parameters changed.

    Attributes
    ----------
    source : str
        The problem file's path.
    cycle : object
        The ``cycle`` argument of :func:`hevoc.load_problem` (a name, path, Cycle or a list).
    mode : str
    formulation : object or None
    cap_power : bool
    overrides : dict
        The keyword overrides (``zeta_min=...``).
    params : dict
        The dotted parameters changed from the file (``{"battery.energy_J": 30e6}``).
    """

    source: str
    cycle: object
    mode: str
    formulation: object = None
    cap_power: bool = False
    overrides: Mapping = dataclasses.field(default_factory=dict)
    params: Mapping = dataclasses.field(default_factory=dict)

    def rebuilt(self, params: Mapping | None = None):
        """The problem this provenance describes, with ``params`` changed on top of its own."""
        from .config import load_problem

        merged = {**self.params, **dict(params or {})}
        return load_problem(self.source, cycle=self.cycle, mode=self.mode, formulation=self.formulation,
                            cap_power=self.cap_power, params=merged, **self.overrides)


def table_keys(data: dict) -> dict[str, tuple[str, ...]]:
    """The keys each table of the parsed problem file ``data`` may hold, by table name."""
    if data.get("kind") == "parallel":
        from .ocp.parallel import file_table_keys

        return file_table_keys(data)
    from .config import section_keys

    return section_keys(data)


def _split(name, keys: dict, where: str) -> tuple[str, str]:
    if not isinstance(name, str):
        raise ParameterError(f"{where}: a parameter name is a string like 'battery.energy_J', got {name!r}")
    valid = [f"{table}.{key}" for table, names in keys.items() for key in names]
    table, _, key = name.rpartition(".")
    if table not in keys or key not in keys[table]:
        raise UnknownKeyError(f"unknown parameter '{name}' in {where}{nearest(name, valid)}; valid parameters: "
                              f"{', '.join(valid)}")
    return table, key


def check_name(name, keys: dict, where: str = "params") -> tuple[str, str]:
    """``(table, key)`` of the dotted parameter ``name`` among the tables ``keys``
    (:func:`table_keys`); an unknown name raises :class:`~hevoc.errors.UnknownKeyError` with the
    nearest valid one.

    Examples
    --------
    >>> from hevoc.config import read_problem_file
    >>> keys = table_keys(read_problem_file("ecocar_phev"))
    >>> check_name("vehicle.mass_kg", keys)
    ('vehicle', 'mass_kg')
    >>> try:
    ...     check_name("vehicle.mas_kg", keys)
    ... except KeyError as exc:
    ...     print(str(exc.args[0]).split(";")[0])
    unknown parameter 'vehicle.mas_kg' in params (did you mean 'vehicle.mass_kg'?)
    """
    return _split(name, keys, where)


def apply_params(data: dict, params: Mapping | None, where: str = "params") -> dict:
    """A copy of the parsed problem file ``data`` with the dotted ``params`` set in it.

    Names are checked against :func:`table_keys` (nearest valid name suggested) and values against
    the type and range of the same key in a file (for a series-hybrid file), before the copy is made;
    ``data`` is not changed.
    """
    if not params:
        return data
    if not isinstance(params, Mapping):
        raise ParameterError(f"{where} must be a mapping of dotted names to values, e.g. "
                             f"{{'battery.energy_J': 30e6}}; got {type(params).__name__}")
    keys = table_keys(data)
    out = copy.deepcopy(data)
    for name, value in params.items():
        table, key = _split(name, keys, where)
        if data.get("kind") != "parallel":
            from .config import check_value, value_spec

            spec = value_spec(table, key)
            if spec is not None:
                value = check_value(value, spec, f"{where}:", name)
        node = out
        for part in table.split("."):
            node = node.setdefault(part, {})
        node[key] = value
    return out


_ASSIGNMENT = re.compile(r"^\s*([A-Za-z_][\w.]*)\s*=(.*)$", re.S)


def parse_assignment(text: str) -> tuple[str, object]:
    """``"battery.energy_J=30e6"`` -> ``("battery.energy_J", 30000000.0)``: the value read as a TOML
    value (numbers, ``true``/``false``, ``[lists]``, ``"strings"``), else kept as the text (which the
    value check then names).

    Examples
    --------
    >>> parse_assignment("battery.energy_J=30e6"), parse_assignment("fuel.name = E85")
    (('battery.energy_J', 30000000.0), ('fuel.name', 'E85'))
    """
    m = _ASSIGNMENT.match(text)
    if not m:
        raise ParameterError(f"--set {text!r}: write NAME=VALUE, e.g. --set battery.energy_J=30e6")
    name, raw = m.group(1), m.group(2).strip()
    if not raw:
        raise ParameterError(f"--set {text!r}: no value after '='; e.g. --set {name}=1.5")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return name, value


# -- the listing: value, unit and source of every parameter ------------------------------------------------------
_HEADER = re.compile(r"^\s*\[\s*([A-Za-z_][\w.]*)\s*\]\s*(?:#\s*(.*))?$")
_KEY_LINE = re.compile(r"^\s*([A-Za-z_]\w*)\s*=")


def _comment(line: str) -> str | None:
    """The comment of a TOML line (a ``#`` outside quotes), stripped, or None."""
    quote = None
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "\"'":
            quote = ch
        elif ch == "#":
            return line[i + 1:].strip()
    return None


def file_sources(path) -> dict[str, str]:
    """The comment each key of a problem file carries (its source), by dotted name; a key without
    a comment of its own takes its table's (``[vehicle]  # assumed (...)``); a comment continued on
    the following comment-only lines is joined."""
    sources, table, table_note, last = {}, "", None, None
    for line in pathlib.Path(path).read_text(encoding="utf-8").splitlines():
        header = _HEADER.match(line)
        if header:
            table, table_note, last = header.group(1), header.group(2), None
            continue
        key = _KEY_LINE.match(line)
        if key:
            name = f"{table}.{key.group(1)}" if table else key.group(1)
            note = _comment(line)
            sources[name] = note if note else (table_note or "")
            last = name if note else None
        elif last and line.lstrip().startswith("#") and line[:1].isspace():
            sources[last] += " " + line.lstrip()[1:].strip()
        else:
            last = None
    return sources


def _defaults(data: dict) -> dict[str, tuple[object, str]]:
    """The default of every component parameter the file leaves out: value and where it is set."""
    from . import components
    from .components.thermal import PackThermal

    classes = {"vehicle": components.Vehicle, "traction": components.Traction, "thermal": PackThermal}
    if "battery" in data:
        classes["battery"] = components.Battery
    if "ultracapacitor" in data:
        classes["ultracapacitor"] = components.Ultracapacitor
    shaft = set(f.name for f in dataclasses.fields(components.ShaftGenset))
    shaft -= set(f.name for f in dataclasses.fields(components.AffineGenset))
    classes["genset"] = components.ShaftGenset if shaft & set(data.get("genset", {})) else components.AffineGenset
    out = {}
    for table, cls in classes.items():
        if table not in data:
            continue
        for f in dataclasses.fields(cls):
            if f.default is not dataclasses.MISSING and f.default is not None and f.name not in data[table]:
                out[f"{table}.{f.name}"] = (f.default, f"default of {cls.__module__}.{cls.__name__}")
    return out


def parameters(name_or_path, params: Mapping | None = None):
    """Every parameter of a problem file with its value, unit and source.

    Parameters
    ----------
    name_or_path : str or path
        A shipped problem's name or a ``.toml`` path, as :func:`hevoc.load_problem` takes.
    params : mapping, optional
        Dotted parameters to change first (their source then says so).

    Returns
    -------
    pandas.DataFrame
        Columns ``key`` (dotted name), ``value``, ``unit`` (empty where dimensionless) and ``source``:
        the file's comment for the key (or its table's), ``default of <component>`` for a component
        default the file leaves out, ``params`` for a changed value.
    """
    import pandas as pd

    from .config import parse_toml, problem_path, unit_of

    path = problem_path(name_or_path)
    data = parse_toml(path)
    changed = apply_params(data, params)
    sources = file_sources(path)
    rows = []

    def walk(node, prefix):
        for key, value in node.items():
            name = f"{prefix}{key}"
            if isinstance(value, dict):
                walk(value, f"{name}.")
            else:
                rows.append((name, value, unit_of(key) or "", sources.get(name, "")))

    walk(changed, "")
    known = {f"{table}.{key}" for table, names in table_keys(changed).items() for key in names}
    rows = [row for row in rows if row[0] in known]  # parameters, not the file's name or kind
    if data.get("kind") != "parallel":
        have = {r[0] for r in rows}
        for name, (value, where) in _defaults(changed).items():
            if name not in have:
                rows.append((name, value, unit_of(name.rpartition(".")[2]) or "", where))
    for name in params or {}:
        rows = [(n, v, u, f"params (file: {s})" if n == name and s else ("params" if n == name else s))
                for n, v, u, s in rows]
    return pd.DataFrame(rows, columns=["key", "value", "unit", "source"], dtype=object)  # 110 cells stay an int


def with_params(problem, params: Mapping | None = None):
    """``problem`` built again from its file with ``params`` changed (on top of those it had)."""
    record = getattr(problem, "provenance", None)
    if record is None:
        raise ParameterError(f"{problem!r} was not loaded from a problem file (no provenance), so it has no "
                             "parameters to change by name; build it with hevoc.load_problem(..., params=...)")
    return record.rebuilt(params)
