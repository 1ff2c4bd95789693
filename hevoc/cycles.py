"""Drive cycles: speed traces, built-in EPA cycles, CSV loading, composites.

A :class:`Cycle` is a sampled speed trace ``speed_mps[k]`` at ``time_s[k]``
(and an optional road grade). The optimal control problem works on the *steps*
between consecutive samples: a cycle of ``n + 1`` samples has ``n`` steps.

Examples
--------
>>> from hevoc import cycles
>>> udds = cycles.load("udds")
>>> udds.n_steps, round(udds.distance_m / 1000, 2)
(1369, 11.99)
>>> composite = cycles.concatenate([cycles.load(n) for n in ("udds", "hwfet", "us06")] * 2)
>>> composite.n_steps
5468
"""

from __future__ import annotations

import dataclasses
import pathlib
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from ._checks import nearest
from .errors import CycleError

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["Cycle", "load", "from_csv", "concatenate", "builtin_names"]

_DATA = pathlib.Path(__file__).resolve().parent / "data" / "cycles"
_BUILTIN = {
    "udds": "udds.csv", "hwfet": "hwfet.csv", "us06": "us06.csv",
    # synthetic refuse-truck cycles (tools/make_truck_cycles.py; statistics in data/cycles/REFUSE.md)
    "approach": "refuse_approach.csv", "route1": "refuse_route1.csv", "route2": "refuse_route2.csv",
    "route3": "refuse_route3.csv", "return": "refuse_return.csv", "shift": "refuse_shift.csv",
}
_OPTIONAL = ("P_pto_W", "P_acc_W", "mass_kg")
_ALIASES = {"ftp72": "udds", "la4": "udds", "hwy": "hwfet", "ftp_highway": "hwfet",
            "route_1": "route1", "route_2": "route2", "route_3": "route3", "full_shift": "shift"}


@dataclasses.dataclass(frozen=True)
class Cycle:
    """A speed trace sampled at ``time_s`` (strictly increasing).

    Parameters
    ----------
    name : str
        A label, e.g. ``"udds"``.
    time_s : array_like
        Sample times in s, strictly increasing.
    speed_mps : array_like
        Vehicle speed in m/s at each sample, >= 0.
    grade_rad : array_like, optional
        Road grade (angle) in rad at each sample; zero if omitted.
    P_pto_W, P_acc_W : array_like, optional
        Mechanical loads on the engine shaft at each sample, W (>= 0): power take-off
        (e.g. a refuse truck's hydraulic packer) and engine-driven accessories. Zero if
        omitted. A step carries the mean of its two samples.
    mass_kg : array_like, optional
        Vehicle mass at each sample, kg (> 0), e.g. an empty truck that fills up; when
        given it replaces the vehicle's ``mass_kg`` (a step uses the mean of its samples).
    """

    name: str
    time_s: np.ndarray
    speed_mps: np.ndarray
    grade_rad: np.ndarray | None = None
    P_pto_W: np.ndarray | None = None
    P_acc_W: np.ndarray | None = None
    mass_kg: np.ndarray | None = None

    def __post_init__(self) -> None:
        t = np.asarray(self.time_s, dtype=float)
        v = np.asarray(self.speed_mps, dtype=float)
        g = np.zeros_like(v) if self.grade_rad is None else np.asarray(self.grade_rad, dtype=float)
        if t.ndim != 1 or v.shape != t.shape or g.shape != t.shape:
            raise CycleError(
                f"cycle '{self.name}': time_s, speed_mps and grade_rad must be 1-D of equal "
                f"length, got shapes {t.shape}, {v.shape}, {g.shape}"
            )
        if t.size < 2:
            raise CycleError(f"cycle '{self.name}': needs at least 2 samples, got {t.size}")
        optional = {}
        for label in _OPTIONAL:
            value = getattr(self, label)
            if value is None:
                continue
            arr = np.asarray(value, dtype=float)
            if arr.shape != t.shape:
                raise CycleError(
                    f"cycle '{self.name}': {label} must have one value per sample ({t.size}), "
                    f"got shape {arr.shape}"
                )
            optional[label] = arr
        for label, arr in (("time_s", t), ("speed_mps", v), ("grade_rad", g), *optional.items()):
            bad = np.flatnonzero(~np.isfinite(arr))
            if bad.size:
                raise CycleError(
                    f"cycle '{self.name}': {label} is not a finite number at row {bad[0]} "
                    f"(value {float(arr[bad[0]])!r}); {bad.size} such row(s)"
                )
        neg = np.flatnonzero(v < 0)
        if neg.size:
            raise CycleError(
                f"cycle '{self.name}': negative speed {float(v[neg[0]])!r} m/s at row {neg[0]}; "
                f"speed must be >= 0 ({neg.size} such row(s))"
            )
        dt = np.diff(t)
        nonincr = np.flatnonzero(dt <= 0)
        if nonincr.size:
            k = nonincr[0] + 1
            raise CycleError(
                f"cycle '{self.name}': time not increasing at row {k} "
                f"(time_s {float(t[k - 1])!r} then {float(t[k])!r})"
            )
        for label, arr in optional.items():
            bad = np.flatnonzero(arr <= 0) if label == "mass_kg" else np.flatnonzero(arr < 0)
            if bad.size:
                need = "> 0" if label == "mass_kg" else ">= 0"
                raise CycleError(
                    f"cycle '{self.name}': {label} is {float(arr[bad[0]])!r} at row {bad[0]}; it "
                    f"must be {need} ({bad.size} such row(s))"
                )
        steep = np.flatnonzero(np.abs(g) >= np.pi / 2)
        if steep.size:
            raise CycleError(
                f"cycle '{self.name}': grade {float(g[steep[0]])!r} rad at row {steep[0]} is not a road "
                "grade; grade_rad must lie in (-pi/2, pi/2)"
            )
        for attr, arr in (("time_s", t), ("speed_mps", v), ("grade_rad", g), *optional.items()):
            arr.setflags(write=False)
            object.__setattr__(self, attr, arr)

    # -- derived figures ---------------------------------------------------------------
    @property
    def n_steps(self) -> int:
        """Number of steps (samples minus one)."""
        return self.time_s.size - 1

    @property
    def step_s(self) -> np.ndarray:
        """Length of each step in s (``n_steps`` values)."""
        return np.diff(self.time_s)

    @property
    def duration_s(self) -> float:
        """Time from the first to the last sample, s."""
        return float(self.time_s[-1] - self.time_s[0])

    @property
    def distance_m(self) -> float:
        """Distance driven, m (trapezoidal integral of the speed)."""
        return float(np.sum(0.5 * (self.speed_mps[1:] + self.speed_mps[:-1]) * self.step_s))

    def step_mean(self, label: str) -> np.ndarray:
        """Mean over each step of the per-sample signal ``label`` (``P_pto_W``, ``P_acc_W``,
        ``mass_kg``, ...): ``n_steps`` values; zeros for a mechanical load the cycle lacks."""
        value = getattr(self, label)
        if value is None:
            if label == "mass_kg":
                raise CycleError(f"cycle '{self.name}' carries no mass_kg")
            return np.zeros(self.n_steps)
        return 0.5 * (value[:-1] + value[1:])

    def head(self, n_steps: int, name: str | None = None) -> "Cycle":
        """The first ``n_steps`` steps of the cycle (every signal), e.g. a short horizon for a test.

        Examples
        --------
        >>> load("route1").head(300).n_steps
        300
        """
        n = int(n_steps)
        if not 1 <= n <= self.n_steps:
            raise CycleError(f"cycle '{self.name}': head needs 1 <= n_steps <= {self.n_steps}, got {n_steps!r}")
        cut = {k: getattr(self, k)[: n + 1] for k in ("time_s", "speed_mps", "grade_rad", *_OPTIONAL)
               if getattr(self, k) is not None}
        return Cycle(name=name or f"{self.name}[:{n}]", **cut)

    @property
    def has_shaft_loads(self) -> bool:
        """True if the cycle carries a nonzero PTO or accessory load."""
        return any(getattr(self, k) is not None and np.any(getattr(self, k) > 0) for k in ("P_pto_W", "P_acc_W"))

    def uniform_step_s(self, rtol: float = 1e-9) -> float:
        """Return the common step length; raise :class:`CycleError` if steps differ.

        Methods that need a uniform time grid (e.g. a fixed-step recursion) call this.
        """
        h = self.step_s
        bad = np.flatnonzero(np.abs(h - h[0]) > rtol * abs(h[0]))
        if bad.size:
            k = bad[0] + 1
            raise CycleError(
                f"cycle '{self.name}': non-uniform step at row {k}: {float(h[bad[0]])!r} s where the "
                f"first step is {float(h[0])!r} s; a uniform step is required here"
            )
        return float(h[0])

    def to_frame(self) -> pd.DataFrame:
        """The trace as a DataFrame with columns ``time_s, speed_mps, grade_rad`` and the
        optional signals the cycle carries (``P_pto_W, P_acc_W, mass_kg``)."""
        cols = {"time_s": self.time_s, "speed_mps": self.speed_mps, "grade_rad": self.grade_rad}
        for label in _OPTIONAL:
            if getattr(self, label) is not None:
                cols[label] = getattr(self, label)
        import pandas as pd

        return pd.DataFrame(cols)

    def __repr__(self) -> str:
        return (
            f"Cycle('{self.name}', {self.n_steps} steps, {self.duration_s:.0f} s, "
            f"{self.distance_m / 1000:.2f} km)"
        )


def builtin_names() -> list[str]:
    """Names of the cycles shipped with hevoc."""
    return sorted(_BUILTIN)


def load(name_or_path: str | pathlib.Path) -> Cycle:
    """Load a built-in cycle by name or a CSV file by path.

    Built-in: the EPA cycles ``udds``, ``hwfet``, ``us06``; the synthetic refuse-truck cycles
    ``approach``, ``route1``, ``route2``, ``route3``, ``return`` and the full working day
    ``shift`` (approach, eight hours of routes, return), which carry PTO and accessory loads
    and the vehicle mass.

    Examples
    --------
    >>> load("us06").n_steps
    600
    """
    text = str(name_or_path)
    key = text.lower()
    key = _ALIASES.get(key, key)
    if key in _BUILTIN:
        return from_csv(_DATA / _BUILTIN[key], name=key)
    path = pathlib.Path(text)
    if path.suffix.lower() == ".csv" or path.exists():
        return from_csv(path)
    raise CycleError(
        f"unknown cycle '{text}'{nearest(key, list(_BUILTIN) + list(_ALIASES))}; built-in cycles: "
        f"{', '.join(builtin_names())}, or give the path of a CSV with columns time_s,speed_mps"
    )


def from_csv(path: str | pathlib.Path, name: str | None = None) -> Cycle:
    """Read a cycle from a CSV with columns ``time_s,speed_mps`` (optional ``grade_rad``,
    ``P_pto_W``, ``P_acc_W``, ``mass_kg``).

    Rows are reported 0-based, counting data rows (the header is not a row).
    """
    path = pathlib.Path(path)
    if not path.exists():
        raise CycleError(f"cycle file '{path}' does not exist")
    cols = _plain_csv(path)
    if cols is None:
        cols = _pandas_csv(path)
    return Cycle(
        name=name or path.stem,
        time_s=cols["time_s"],
        speed_mps=cols["speed_mps"],
        grade_rad=cols.get("grade_rad"),
        **{k: cols.get(k) for k in _OPTIONAL},
    )


def _plain_csv(path: pathlib.Path) -> dict | None:
    """The columns of a plain CSV (UTF-8, a header of known names with both required ones, then
    rows of as many decimal numbers, no quotes, no empty cells) read without pandas (whose import
    costs a command-line solve a third of a second); None for any other file, which
    :func:`_pandas_csv` reads or explains. Both give the same floats (correctly rounded decimal
    conversion; checked on every built-in cycle by the tests)."""
    try:
        text = path.read_bytes().decode("utf-8")
    except (OSError, UnicodeDecodeError):
        return None
    lines = [ln for ln in text.splitlines() if ln]
    if len(lines) < 2 or any(ch in ln for ln in lines for ch in "\"' \t") or any("_" in ln for ln in lines[1:]):
        return None  # quotes, blanks, digit separators: pandas' rules
    header = [c.strip() for c in lines[0].split(",")]
    allowed = ["time_s", "speed_mps", "grade_rad", *_OPTIONAL]
    if (len(set(header)) != len(header) or not {"time_s", "speed_mps"} <= set(header)
            or any(c not in allowed for c in header)):
        return None
    cells = ",".join(lines[1:]).split(",")
    if len(cells) != len(header) * (len(lines) - 1) or not all(cells):
        return None
    try:
        values = np.array([float(c) for c in cells], dtype=float)
    except ValueError:
        return None
    if not np.all(np.isfinite(values)):
        return None  # "inf", "nan": pandas' own reading of them holds
    table = values.reshape(len(lines) - 1, len(header))
    return {c: np.ascontiguousarray(table[:, j]) for j, c in enumerate(header)}


def _pandas_csv(path: pathlib.Path) -> dict:
    """The columns of any CSV pandas reads, with the error that says what is wrong with the file."""
    import pandas as pd

    try:
        df = pd.read_csv(path)
    except UnicodeDecodeError as exc:
        where = f"{exc.reason}"
        try:  # pandas decodes in chunks: the offset in the file is found again on the bytes
            data = path.read_bytes()
            data.decode("utf-8")
        except UnicodeDecodeError as full:
            line = data.count(b"\n", 0, full.start) + 1
            where = f"byte {full.start}, line {line}: {full.reason}"
        except OSError:
            pass
        raise CycleError(f"cycle file '{path}' is not UTF-8 text ({where}); save it as UTF-8 CSV with columns "
                         "time_s,speed_mps") from None
    except Exception as exc:  # pandas raises several types for unreadable files
        reason = " ".join(str(exc).split()) or type(exc).__name__
        raise CycleError(f"cycle file '{path}' is not a readable CSV: {reason}; expected a header line "
                         "time_s,speed_mps[,grade_rad,P_pto_W,P_acc_W,mass_kg] and one number per column on "
                         "every row") from None
    df.columns = [str(c).strip() for c in df.columns]
    required = ["time_s", "speed_mps"]
    allowed = required + ["grade_rad", *_OPTIONAL]
    for col in required:
        if col not in df.columns:
            raise CycleError(
                f"cycle file '{path}': missing column '{col}'{nearest(col, df.columns)}; "
                f"columns found: {', '.join(df.columns)}; expected time_s,speed_mps[,grade_rad]"
            )
    extra = [c for c in df.columns if c not in allowed]
    if extra:
        raise CycleError(
            f"cycle file '{path}': unknown column '{extra[0]}'{nearest(extra[0], allowed)}; "
            "expected time_s,speed_mps[,grade_rad,P_pto_W,P_acc_W,mass_kg]"
        )
    cols = {}
    for col in df.columns:
        values = pd.to_numeric(df[col], errors="coerce")
        bad = np.flatnonzero(values.isna().to_numpy() & df[col].notna().to_numpy())
        if bad.size:
            raise CycleError(
                f"cycle file '{path}': column {col} row {bad[0]} is not a number "
                f"({df[col].iloc[bad[0]]!r})"
            )
        cols[col] = values.to_numpy(dtype=float)
    return cols


def concatenate(parts: Sequence[Cycle], name: str | None = None) -> Cycle:
    """Join cycles end to start into one composite cycle.

    Each part is shifted in time to start where the previous one ended, and the
    joint sample is shared (so the composite has the sum of the parts' steps).
    The speeds at a joint must agree; EPA cycles start and end at rest.

    Examples
    --------
    >>> c = concatenate([load("udds"), load("hwfet")])
    >>> c.name, c.n_steps
    ('udds+hwfet', 2134)
    """
    parts = list(parts)
    if not parts:
        raise CycleError("concatenate needs at least one cycle")
    t = [parts[0].time_s]
    v = [parts[0].speed_mps]
    g = [parts[0].grade_rad]
    present = [k for k in _OPTIONAL if any(getattr(p, k) is not None for p in parts)]
    if "mass_kg" in present and not all(p.mass_kg is not None for p in parts):
        missing = next(p.name for p in parts if p.mass_kg is None)
        raise CycleError(f"cannot join: '{missing}' carries no mass_kg while other parts do")

    def signal(part, key):
        value = getattr(part, key)
        return np.zeros(part.time_s.size) if value is None else value

    extra = {k: [signal(parts[0], k)] for k in present}
    for prev, cur in zip(parts[:-1], parts[1:]):
        if abs(prev.speed_mps[-1] - cur.speed_mps[0]) > 1e-9:
            raise CycleError(
                f"cannot join '{prev.name}' (ends at {float(prev.speed_mps[-1])!r} m/s) to '{cur.name}' "
                f"(starts at {float(cur.speed_mps[0])!r} m/s): speeds at a joint must agree"
            )
        shift = t[-1][-1] - cur.time_s[0]
        t.append(cur.time_s[1:] + shift)
        v.append(cur.speed_mps[1:])
        g.append(cur.grade_rad[1:])
        for k in present:  # the joint sample keeps the earlier part's value
            extra[k].append(signal(cur, k)[1:])
    return Cycle(
        name=name or "+".join(p.name for p in parts),
        time_s=np.concatenate(t),
        speed_mps=np.concatenate(v),
        grade_rad=np.concatenate(g),
        **{k: np.concatenate(extra[k]) for k in present},
    )
