"""The cases of a design study: the factorial of parameter values, cycles, modes and methods (or a
list of explicit cases), each with a key that names it for good.

A case's key is the SHA-256 of the canonical JSON of everything that decides its result: the problem
file's content (its SHA-256 and file name, not its path: a study moved to another folder or machine
keeps its keys), the cycle (a built-in cycle by name, any other by the SHA-256 of its samples), the
mode, the method and its options, the changed parameters, the problem's overrides, formulation and
``cap_power``, and hevoc's version. Two cases with the same key are the same solve: a study finds
the cases it has already run by their keys (:mod:`hevoc.study.store`), and a new version of hevoc
runs everything again.

Values of a parameter are a list (Python), or on the command line ``START:STOP:COUNT`` (COUNT evenly
spaced values, both ends included) or a comma list ``a,b,c`` (:func:`parse_values`).

Examples
--------
>>> parse_values("10e6:40e6:4")
[10000000.0, 20000000.0, 30000000.0, 40000000.0]
>>> parse_values("0.85,1.0"), parse_values("110"), parse_values("100:120:3"), parse_values("[3.1, 3.5]")
([0.85, 1.0], [110], [100, 110, 120], [[3.1, 3.5]])
>>> parse_values("1:2")
Traceback (most recent call last):
...
hevoc.errors.ParameterError: values '1:2': a range is START:STOP:COUNT (three numbers, COUNT an integer >= 2), e.g. 10e6:40e6:7; or give a comma list a,b,c
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import numbers
import pathlib
import tomllib
from collections.abc import Mapping, Sequence

import numpy as np

from ..errors import ParameterError

__all__ = ["Case", "ProblemSource", "StudySpec", "build_cases", "canonical_json", "parse_values", "cycle_label"]

#: significant digits kept of a value of a range (10e6:40e6:7 gives 15e6, not 15000000.000000002)
RANGE_DIGITS = 12
#: the case keys of an explicit case besides the dotted parameters
CASE_FIELDS = ("cycle", "mode", "method", "options", "params")


def _scalar(text: str, where: str):
    """One value of a ``--set``: a TOML value (number, true/false, "string"), else the text."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_values(text: str, where: str | None = None) -> list:
    """The values of ``START:STOP:COUNT`` (COUNT evenly spaced, ends included; integers where both
    ends are integers and every value is one), of a comma list ``a,b,c``, or of one value (a TOML
    value: a number, ``true``, ``"text"``; ``[a, b]`` is one list value, for a list-valued parameter).

    Parameters
    ----------
    text : str
    where : str, optional
        What to name in an error (``"--set battery.energy_J=..."``).

    Returns
    -------
    list
    """
    where = where or f"values {text!r}"
    text = str(text).strip()
    if not text:
        raise ParameterError(f"{where}: no value; give START:STOP:COUNT, a comma list a,b,c or one value")
    if text.startswith("["):  # one value of a list-valued parameter (a V_oc table): a TOML list
        value = _scalar(text, where)
        if not isinstance(value, list):
            raise ParameterError(f"{where}: {text!r} is not a TOML list; write [a, b, c]")
        return [value]
    if ":" in text:
        parts = [p.strip() for p in text.split(":")]
        numbers_ = [_scalar(p, where) for p in parts]
        ok = (len(parts) == 3 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in numbers_)
              and isinstance(numbers_[2], int) and numbers_[2] >= 2)
        if not ok:
            raise ParameterError(f"{where}: a range is START:STOP:COUNT (three numbers, COUNT an integer >= 2), "
                                 "e.g. 10e6:40e6:7; or give a comma list a,b,c")
        start, stop, count = numbers_
        if not (math.isfinite(start) and math.isfinite(stop)):
            raise ParameterError(f"{where}: the ends of a range must be finite numbers, got {start!r} and {stop!r}")
        grid = np.linspace(float(start), float(stop), count)
        if isinstance(start, int) and isinstance(stop, int) and all(float(v).is_integer() for v in grid):
            return [int(round(v)) for v in grid]
        return [float(f"{v:.{RANGE_DIGITS}g}") for v in grid]
    items = [p.strip() for p in text.split(",")]
    if any(not p for p in items):
        raise ParameterError(f"{where}: an empty item in the comma list {text!r}; write a,b,c")
    return [_scalar(p, where) for p in items]


def _plain(value, where: str):
    """``value`` as plain JSON-ready Python (numpy numbers and arrays, tuples), or an error naming it."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, (numbers.Integral, np.integer)):
        return int(value)
    if isinstance(value, (numbers.Real, np.floating)):
        x = float(value)
        if not math.isfinite(x):
            raise ParameterError(f"{where}: {value!r} is not a finite number")
        return x
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        return [_plain(v, where) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _plain(v, f"{where}.{k}") for k, v in value.items()}
    raise ParameterError(f"{where}: a {type(value).__name__} cannot be part of a case (a study keys each case by "
                         "its inputs as JSON); give a number, a string, a boolean or a list of them")


def canonical_json(obj) -> str:
    """The canonical JSON of ``obj`` (sorted keys, no spaces, floats by their shortest repr)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


@dataclasses.dataclass(frozen=True)
class ProblemSource:
    """A problem file as a case carries it: its text travels with the case, so a worker on another
    machine builds the same problem (:meth:`local_path`)."""

    filename: str
    text: str
    sha256: str
    path: str

    @classmethod
    def of(cls, name_or_path) -> "ProblemSource":
        from ..config import problem_path

        path = problem_path(name_or_path)
        raw = path.read_bytes()
        return cls(path.name, raw.decode("utf-8", errors="replace"), hashlib.sha256(raw).hexdigest(),
                   str(path.resolve()))

    def local_path(self) -> str:
        """A path of this file here: the original where it exists with the same content, else a
        copy written (atomically) into a cache folder of the temporary directory."""
        import os
        import tempfile

        from .. import _atomic

        here = pathlib.Path(self.path)
        try:
            if hashlib.sha256(here.read_bytes()).hexdigest() == self.sha256:
                return str(here)
        except OSError:
            pass
        folder = pathlib.Path(tempfile.gettempdir()) / f"hevoc-study-{os.getuid()}" / self.sha256
        target = folder / self.filename
        if not target.is_file():
            folder.mkdir(parents=True, exist_ok=True)
            _atomic.write_text(target, self.text)
        return str(target)


def _cycle_id(cycle) -> object:
    """The key's view of a cycle: a built-in name as given, any other by the SHA-256 of its samples."""
    if isinstance(cycle, str):
        return cycle
    if isinstance(cycle, tuple):
        return [_cycle_id(c) for c in cycle]
    digest = hashlib.sha256(cycle.name.encode())
    for field in ("time_s", "speed_mps", "grade_rad", "P_pto_W", "P_acc_W", "mass_kg"):
        values = getattr(cycle, field)
        digest.update(field.encode())
        if values is not None:
            digest.update(np.ascontiguousarray(values, dtype=float).tobytes())
    return {"name": cycle.name, "sha256": digest.hexdigest()}


def cycle_label(cycle) -> str:
    """The name a case's cycle has in the table: a name, a cycle's own name, ``a+b`` for a composite."""
    if isinstance(cycle, str):
        return cycle
    if isinstance(cycle, tuple):
        return "+".join(cycle_label(c) for c in cycle)
    return cycle.name


@dataclasses.dataclass(frozen=True)
class Case:
    """One solve of a study: everything a worker needs, and its key.

    Attributes
    ----------
    key : str
        SHA-256 (hex) of :meth:`inputs` as canonical JSON.
    problem : ProblemSource
    cycle : str, Cycle or tuple of them
        A built-in cycle name, a :class:`~hevoc.cycles.Cycle`, or a composite.
    mode, method : str
    params : dict
        The dotted parameters changed from the file (the problem's own and the case's).
    options : dict
        The method's options (keywords of :func:`hevoc.solve`).
    formulation : object or None
    cap_power : bool
    overrides : dict
        :func:`hevoc.load_problem`'s keyword overrides.
    trajectories : bool
        Return the solution's table too (an output choice: not part of the key).
    sensitivities : tuple of str
        Dotted parameters whose derivatives of the optimum the row also holds
        (:func:`hevoc.sensitivity`; collocation cases only; part of the key when given).
    """

    key: str
    problem: ProblemSource
    cycle: object
    mode: str
    method: str
    params: Mapping
    options: Mapping
    formulation: object = None
    cap_power: bool = False
    overrides: Mapping = dataclasses.field(default_factory=dict)
    trajectories: bool = False
    sensitivities: tuple = ()

    @property
    def cycle_name(self) -> str:
        return cycle_label(self.cycle)

    def columns(self) -> dict:
        """The input columns of the case's row: key, every changed parameter (a list value as its JSON
        text), cycle, mode, method."""
        params = {k: json.dumps(v) if isinstance(v, list) else v for k, v in self.params.items()}
        return {"key": self.key, **params, "cycle": self.cycle_name, "mode": self.mode, "method": self.method}


def case_inputs(problem: ProblemSource, cycle, mode, method, params, options, formulation, cap_power,
                overrides) -> dict:
    """Everything that decides a case's result, as plain JSON values (the key's contents)."""
    from .. import __version__

    return {
        "hevoc": __version__,
        "problem": {"file": problem.filename, "sha256": problem.sha256},
        "cycle": _cycle_id(cycle),
        "mode": mode,
        "method": method,
        "params": _plain(dict(params), "params"),
        "options": _plain(dict(options), f"options of method '{method}'"),
        "formulation": None if formulation is None else repr(formulation),
        "cap_power": bool(cap_power),
        "overrides": _plain(dict(overrides), "overrides"),
    }


def case_key(inputs: dict) -> str:
    """The SHA-256 (hex) of the canonical JSON of a case's inputs."""
    return hashlib.sha256(canonical_json(inputs).encode("utf-8")).hexdigest()


@dataclasses.dataclass(frozen=True)
class StudySpec:
    """What every case of a study shares: the problem file and how it is loaded."""

    problem: ProblemSource
    data: Mapping = dataclasses.field(repr=False)
    params: Mapping = dataclasses.field(default_factory=dict)
    cycle: object = "udds"
    mode: str = "cs"
    formulation: object = None
    cap_power: bool = False
    overrides: Mapping = dataclasses.field(default_factory=dict)

    @classmethod
    def of(cls, problem, cap_power: bool | None = None) -> "StudySpec":
        """The spec of ``problem``: a problem name or path, or a loaded problem (its provenance)."""
        from ..config import parse_toml, problem_path

        if isinstance(problem, (str, pathlib.Path)):
            source = ProblemSource.of(problem)
            return cls(source, parse_toml(problem_path(problem)), cap_power=bool(cap_power))
        record = getattr(problem, "provenance", None)
        if record is None:
            raise ParameterError(f"a study needs the problem's file: {problem!r} was not loaded from one (no "
                                 "provenance); give its name or path, or load it with hevoc.load_problem")
        _check_formulation(record.formulation)
        source = ProblemSource.of(record.source)
        return cls(source, parse_toml(problem_path(record.source)), dict(record.params), _resolved_cycle(record.cycle),
                   record.mode, record.formulation, bool(record.cap_power if cap_power is None else cap_power),
                   dict(record.overrides))

    @property
    def kind(self) -> str:
        """``"ocp"`` for a file that loads as a general model (a pack temperature, the parallel
        hybrid), else ``"series"``: which options classes its methods take."""
        return "ocp" if self.data.get("kind") == "parallel" or "thermal" in self.data else "series"


def _check_formulation(formulation) -> None:
    from ..formulations import CustomCost

    if isinstance(formulation, CustomCost):
        raise ParameterError("a study cannot key a CustomCost (its cost is a Python function, not a value): "
                             "sweep a problem with a standard mode, or solve the cases one by one")


def _resolved_cycle(cycle):
    """A case's cycle as it travels: a built-in name as it is, a CSV path as its Cycle (read here, so
    a worker elsewhere needs no file), a list as a composite tuple; errors name the bad cycle."""
    from .. import cycles as cycles_

    if isinstance(cycle, cycles_.Cycle):
        return cycle
    if isinstance(cycle, (str, pathlib.Path)):
        text = str(cycle)
        if pathlib.Path(text).is_file():
            return cycles_.load(text)
        if "+" in text:
            return tuple(_resolved_cycle(p) for p in text.split("+"))
        cycles_.load(text)  # a built-in name (or an alias), else a CycleError naming the nearest
        return text
    if isinstance(cycle, Sequence) and len(cycle) > 0:
        parts = tuple(_resolved_cycle(c) for c in cycle)
        return parts[0] if len(parts) == 1 else parts
    raise ParameterError(f"a cycle is a built-in name, a CSV path, a Cycle or a list of them (a composite); got "
                         f"{cycle!r}")


def _as_list(value, what: str) -> list:
    if value is None:
        return []
    if isinstance(value, (str, pathlib.Path)) or not isinstance(value, (Sequence, np.ndarray)):
        return [value]
    out = list(value)
    if not out:
        raise ParameterError(f"{what} is empty; give at least one")
    return out


def _check_params(spec: StudySpec, params: Mapping) -> dict:
    """``params`` (dotted name -> value) checked as the file's own values (an unknown name with the
    nearest valid one); returns them as plain values."""
    from ..params import apply_params

    plain = {name: _plain(value, f"parameter {name}") for name, value in params.items()}
    apply_params(dict(spec.data), {**spec.params, **plain}, where="the study's params")
    return plain


def _check_mode(spec: StudySpec, mode) -> str:
    from .._checks import check_choice

    if not isinstance(mode, str):
        raise ParameterError(f"a mode is a string (cs, cd, free, or one the problem file declares), got {mode!r}")
    return check_choice(mode, list(spec.data.get("modes", {})), "mode")


def _check_method(spec: StudySpec, method, options: Mapping | None) -> dict:
    """The options of ``method`` (validated by its options class: an unknown name gets the nearest)."""
    from .._checks import check_choice
    from ..options import options_for
    from ..solve import METHODS, OCP_METHODS

    valid = list(OCP_METHODS if spec.kind == "ocp" else METHODS)
    check_choice(method, valid, "method")
    opts = dict((options or {}).get(method, {})) if options else {}
    options_for(spec.kind, method).from_kwargs(opts)
    return opts


def _options_of(options, methods) -> dict:
    """``options``: ``{method: {name: value}}``, each method one of the study's."""
    if not options:
        return {}
    if not isinstance(options, Mapping):
        raise ParameterError(f"options must be a mapping {{method: {{name: value}}}}, got {type(options).__name__}")
    from .._checks import check_choice

    for method, given in options.items():
        check_choice(method, list(methods), "method in options (the study's methods)")
        if not isinstance(given, Mapping):
            raise ParameterError(f"options of method '{method}' must be a mapping {{name: value}}, got "
                                 f"{type(given).__name__}")
    return {m: dict(v) for m, v in options.items()}


def _make_case(spec: StudySpec, params: dict, cycle, mode: str, method: str, options: dict,
               trajectories: bool) -> Case:
    merged = {**spec.params, **params}
    inputs = case_inputs(spec.problem, cycle, mode, method, merged, options, spec.formulation, spec.cap_power,
                         spec.overrides)
    return Case(case_key(inputs), spec.problem, cycle, mode, method, merged, options, spec.formulation,
                spec.cap_power, dict(spec.overrides), trajectories)


def check_sensitivities(spec: StudySpec, names) -> tuple:
    """The dotted parameter names of a study's sensitivities, checked against the problem's file."""
    from ..params import check_name, table_keys

    names = _as_list(names, "sensitivities")
    keys = table_keys(spec.data)
    for name in names:
        if not isinstance(name, str):
            raise ParameterError(f"sensitivities are dotted parameter names, got {name!r}")
        check_name(name, keys, "sensitivities")
    return tuple(dict.fromkeys(names))


def _with_sensitivities(spec: StudySpec, case: Case, names: tuple) -> Case:
    """``case`` with the (checked) sensitivity ``names``, which are part of its key."""
    inputs = case_inputs(spec.problem, case.cycle, case.mode, case.method, case.params, case.options,
                         spec.formulation, spec.cap_power, spec.overrides)
    inputs["sensitivities"] = list(names)
    return dataclasses.replace(case, key=case_key(inputs), sensitivities=names)


def build_cases(problem, params: Mapping | None = None, cycles=None, modes=None, methods=None, *,
                cases: Sequence[Mapping] | None = None, options: Mapping | None = None,
                cap_power: bool | None = None, trajectories: bool = False, sensitivities=None) -> list[Case]:
    """The cases of a study, checked before anything runs (names, values, modes, methods, options).

    Parameters
    ----------
    problem : str, path or Problem
        A problem name or ``.toml`` path, or a problem loaded by :func:`hevoc.load_problem` (its
        parameters, cycle, mode and overrides are the study's defaults).
    params : mapping, optional
        ``{dotted name: values}``: a list of values (or one value) per parameter.
    cycles, modes, methods : list, optional
        Each entry one value of the factorial (a cycle may be a list: a composite). Defaults: the
        problem's cycle and mode (``udds`` and ``cs`` for a name), ``collocation``.
    cases : list of mappings, optional
        Explicit cases instead of the factorial: each ``{"cycle": ..., "mode": ..., "method": ...,
        "options": {...}, "battery.energy_J": 30e6, ...}`` (dotted names are parameters; or a
        ``"params"`` mapping); what a case leaves out is the study's default.
    options : mapping, optional
        ``{method: {name: value}}``: keywords of :func:`hevoc.solve` for a method of the study.
    cap_power : bool, optional
    trajectories : bool
    sensitivities : list of str, optional
        Dotted parameters whose derivatives of the optimum (:func:`hevoc.sensitivity`) the rows of the
        collocation cases also hold (``dcost_g/d<name>``, ``dzeta_final/d<name>``, ...).

    Returns
    -------
    list of Case
        In the factorial's order (parameters in the order given, then cycles, modes, methods); a
        case that occurs twice is kept once.
    """
    spec = StudySpec.of(problem, cap_power)
    default_methods = _as_list(methods, "methods") or ["collocation"]
    out: list[Case] = []
    if cases is not None:
        if params or cycles is not None or modes is not None:
            raise ParameterError("give explicit cases= or the factorial's params/cycles/modes, not both")
        for i, raw in enumerate(cases):
            if not isinstance(raw, Mapping):
                raise ParameterError(f"case {i} must be a mapping (cycle, mode, method, dotted parameters), got "
                                     f"{type(raw).__name__}")
        used = list(dict.fromkeys([*default_methods, *(raw.get("method", default_methods[0]) for raw in cases)]))
        opts = _options_of(options, used)
        for raw in cases:
            given = dict(raw.get("params", {}))
            given.update({k: v for k, v in raw.items() if k not in CASE_FIELDS})
            method = raw.get("method", default_methods[0])
            case_opts = {method: dict(raw["options"])} if "options" in raw else opts
            out.append(_make_case(spec, _check_params(spec, given), _resolved_cycle(raw.get("cycle", spec.cycle)),
                                  _check_mode(spec, raw.get("mode", spec.mode)), method,
                                  _check_method(spec, method, case_opts), trajectories))
    else:
        opts = _options_of(options, default_methods)
        params = dict(params or {})
        names = list(params)
        value_lists = []
        for name in names:
            values = _as_list(params[name], f"the values of {name}")
            for v in values:
                _check_params(spec, {name: v})
            value_lists.append([_plain(v, f"parameter {name}") for v in values])
        cycle_list = [_resolved_cycle(c) for c in (_as_list(cycles, "cycles") or [spec.cycle])]
        mode_list = [_check_mode(spec, m) for m in (_as_list(modes, "modes") or [spec.mode])]
        method_opts = {m: _check_method(spec, m, opts) for m in default_methods}
        for values in itertools.product(*value_lists):
            point = dict(zip(names, values))
            for cycle, mode, method in itertools.product(cycle_list, mode_list, default_methods):
                out.append(_make_case(spec, point, cycle, mode, method, method_opts[method], trajectories))
    if sensitivities:
        names = check_sensitivities(spec, sensitivities)
        out = [_with_sensitivities(spec, case, names) if case.method == "collocation" else case for case in out]
    seen, unique = set(), []
    for case in out:
        if case.key not in seen:
            seen.add(case.key)
            unique.append(case)
    return unique
