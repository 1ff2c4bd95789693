"""A study's results on disk: a folder of Parquet files, one per chunk of finished cases, each
written whole or not at all.

Layout of a store (a folder, e.g. ``study.parquet/``)::

    part-<time ns>-<pid>-<seq>.parquet   one chunk of rows, one row per finished case
    trajectories/<key>.parquet           a case's Solution table (sweeps with trajectories=True)

Every file is written to a temporary file in the same folder, flushed, synced and renamed into
place (:func:`hevoc._atomic.write_file`): a study killed at any moment leaves complete chunks and
at most a hidden temporary file (ignored, removed after an hour), never a half-written chunk. A
trajectory is written before the chunk whose row names it.

:func:`read_store` gives one pandas table of every case, one row per key (a key written twice, by a
re-run of failed cases, keeps its latest row), sorted by key, with its columns in one order: the
key, the parameters (alphabetical), ``cycle, mode, method, success, status, error``, the Solution's
figures (alphabetical, then the dotted ones), then ``trajectory, wall_s, cpu_s, host,
hevoc_version``. Each column's type is decided from all of its values at once (booleans, integers,
numbers with integers promoted to floats, text; a missing value is None or NaN), never from how the
rows were split into chunks, so a study interrupted and resumed reads back exactly as one run
without a stop. A folder holding files that are not a study's is refused (a store is never
written into someone's home folder by a mistyped path).

Examples
--------
>>> import tempfile, pathlib
>>> store = Store(pathlib.Path(tempfile.mkdtemp()) / "study.parquet")
>>> _ = store.write_chunk([{"key": "b", "x.y": 2, "fuel_g": 1.5, "success": True},
...                        {"key": "a", "x.y": 1, "fuel_g": None, "success": False}], params=["x.y"])
>>> store.read()[["key", "x.y", "success", "fuel_g"]].to_dict("list")
{'key': ['a', 'b'], 'x.y': [1, 2], 'success': [False, True], 'fuel_g': [nan, 1.5]}
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import re
import time

from ..errors import ParameterError

__all__ = ["Store", "MemoryStore", "open_store", "read_store", "read_trajectory", "table_of", "volatile_columns"]

PART_PREFIX = "part-"
PART_SUFFIX = ".parquet"
TRAJECTORIES = "trajectories"
#: the schema metadata of a chunk naming its parameter columns
PARAMS_METADATA = b"hevoc.params"
#: columns after the key and the parameters, in this order
LEADING = ("cycle", "mode", "method", "success", "status", "error")
#: the last columns: where the case ran and how long it took
TRAILING = ("trajectory", "wall_s", "cpu_s", "host", "hevoc_version")
#: columns that change from run to run of the same case (timings, memory, where and on how many
#: threads it ran: a Dask worker sets OPENBLAS_NUM_THREADS itself, a study's workers run numba on one)
_VOLATILE = ("wall_s", "cpu_s", "host", "build_s", "transcription_s", "solve_s", "diagnostics.blas_threads",
             "diagnostics.threads")
_VOLATILE_SUFFIX = re.compile(r"(_s|_ms|_MB)$")
_PART_NAME = re.compile(r"^part-\d+-\d+-\d+\.parquet$")


# -- column types ---------------------------------------------------------------------------------------------
def _kind(value) -> str | None:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return None
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, int):
        return "int"
    if isinstance(value, float):
        return "float"
    return "str"


def _text(value) -> str:
    """A value of a mixed column as text; an integral float as the integer (a chunk may have turned
    the integer 1 into 1.0 beside other numbers: the text is the same either way)."""
    if isinstance(value, str):
        return value
    if isinstance(value, float) and value.is_integer() and abs(value) < 2.0**53:
        return str(int(value))
    return json.dumps(value)


def coerce(values: list) -> tuple[list, str]:
    """``values`` of one column as one type, and its kind (``"null"``, ``"bool"``, ``"int"``,
    ``"float"``, ``"str"``): integers with floats become floats, any other mix text (a number as its
    JSON text, an integral float as its integer); missing values (None, NaN) stay None."""
    kinds = {_kind(v) for v in values} - {None}
    missing = [_kind(v) is None for v in values]
    if not kinds:
        return [None] * len(values), "null"
    if kinds == {"int", "float"}:
        kinds = {"float"}
    if len(kinds) > 1:
        return [None if m else _text(v) for v, m in zip(values, missing)], "str"
    kind = kinds.pop()
    if kind == "float":
        return [None if m else float(v) for v, m in zip(values, missing)], kind
    return [None if m else v for v, m in zip(values, missing)], kind


def _series(values: list):
    """One column of the pandas table (see :func:`coerce`): booleans with a missing value are objects,
    integers with one floats (NaN)."""
    import numpy as np
    import pandas as pd

    values, kind = coerce(values)
    if kind == "null":
        return pd.Series(np.full(len(values), np.nan))
    if kind == "float" or (kind == "int" and None in values):
        return pd.Series(np.array([np.nan if v is None else float(v) for v in values], dtype=float))
    if kind == "int":
        return pd.Series(np.array(values, dtype=np.int64))
    if kind == "bool":
        return pd.Series(np.array(values, dtype=bool)) if None not in values else pd.Series(values, dtype=object)
    return pd.Series(values, dtype="str" if None not in values else object)


def _ordered(columns, params) -> list[str]:
    params = sorted(c for c in set(params) if c in columns)
    fixed = {"key", *params, *LEADING, *TRAILING}
    rest = [c for c in columns if c not in fixed]
    plain = sorted(c for c in rest if "." not in c)
    dotted = sorted(c for c in rest if "." in c)
    head = [c for c in ("key", *params, *LEADING) if c in columns]
    tail = [c for c in TRAILING if c in columns]
    return head + plain + dotted + tail


def table_of(rows: list[dict], params=(), order: list[str] | None = None):
    """The pandas table of ``rows`` (one dict per case): one row per key (the last row of a key
    kept), sorted by key unless ``order`` (a list of keys) gives the order (keys not in it dropped);
    columns and types as the module notes say."""
    import pandas as pd

    latest = {}
    for row in rows:
        latest[row["key"]] = row
    keys = sorted(latest) if order is None else [k for k in order if k in latest]
    columns: dict[str, None] = {}
    for key in keys:
        columns.update(dict.fromkeys(latest[key]))
    names = _ordered(list(columns), params)
    data = {name: _series([latest[k].get(name) for k in keys]) for name in names}
    table = pd.DataFrame(data, columns=names) if keys else pd.DataFrame(columns=names)
    return table.reset_index(drop=True)


def volatile_columns(table) -> list[str]:
    """The columns of a study's table that change when the same case runs again: ``wall_s``,
    ``cpu_s``, ``host``, the Solution's ``build_s, transcription_s, solve_s``, the threads it ran on
    (``diagnostics.threads``, ``diagnostics.blas_threads``) and every figure whose name ends in
    ``_s``, ``_ms`` or ``_MB`` (a method's timings and memory, e.g. ``diagnostics.backward_s``,
    ``diagnostics.peak_rss_MB``). Drop them to compare two runs."""
    return [c for c in table.columns
            if c in _VOLATILE or ("." in c and _VOLATILE_SUFFIX.search(c.rpartition(".")[2]))]


# -- the stores ---------------------------------------------------------------------------------------------
class MemoryStore:
    """A study kept in memory (``store=None``): nothing is written, nothing resumes."""

    path = None

    def __init__(self):
        self._rows: list[dict] = []
        self._params: set[str] = set()

    def finished(self) -> dict:
        """``{key: success}`` of every case stored."""
        return {row["key"]: bool(row.get("success")) for row in self._rows}

    def write_chunk(self, rows: list[dict], params=()) -> None:
        self._rows.extend(rows)
        self._params.update(params)

    def write_trajectory(self, key: str, table) -> str:
        raise ParameterError("trajectories are written into a store: give store='study.parquet'")

    def read(self, order: list[str] | None = None):
        return table_of(self._rows, self._params, order)


class Store:
    """A study's folder of Parquet chunks (see the module notes).

    Parameters
    ----------
    path : path
        The folder (created if missing; its parent must exist). An existing folder must be a store
        (only chunks, trajectories and hidden temporary files in it).
    """

    def __init__(self, path):
        self.path = pathlib.Path(path)
        self._seq = 0
        if self.path.exists() and not self.path.is_dir():
            raise ParameterError(f"store '{self.path}' is a file; a study's store is a folder of Parquet chunks "
                                 "(give a new name, e.g. study.parquet)")
        if not self.path.exists():
            if not self.path.parent.is_dir():
                raise ParameterError(f"store '{self.path}': its folder '{self.path.parent}' does not exist")
            try:
                self.path.mkdir()
            except FileExistsError:
                pass
            except OSError as exc:
                raise ParameterError(f"store '{self.path}' cannot be created ({exc.strerror or exc})") from None
        if not os.access(self.path, os.W_OK):
            raise ParameterError(f"store '{self.path}' is not writable")
        foreign = sorted(p.name for p in self.path.iterdir()
                         if not (p.name.startswith(".") or _PART_NAME.match(p.name)
                                 or (p.name == TRAJECTORIES and p.is_dir())))
        if foreign:
            raise ParameterError(f"'{self.path}' is not a study store: it holds {', '.join(foreign[:5])}"
                                 f"{' ...' if len(foreign) > 5 else ''}; give a new folder or an existing store")
        from .. import _atomic

        _atomic.clean_stale(self.path, f".{PART_PREFIX}*.tmp")
        _atomic.clean_stale(self.path / TRAJECTORIES, ".*.tmp")

    def parts(self) -> list[pathlib.Path]:
        """The chunks, in the order they were written."""
        return sorted(p for p in self.path.iterdir() if _PART_NAME.match(p.name))

    def _read_parts(self, columns=None):
        import pyarrow.parquet as pq

        import pyarrow as pa

        rows, params = [], set()
        for part in self.parts():
            try:
                table = pq.read_table(part, columns=columns)
            except (OSError, pa.ArrowException) as exc:
                reason = " ".join(str(exc).split())[:200]
                raise ParameterError(f"store '{self.path}': the chunk {part.name} cannot be read ({reason}); hevoc "
                                     "writes whole chunks only, so it was changed or copied in part since: move it out "
                                     "of the store, and its cases run again") from None
            params.update(json.loads((table.schema.metadata or {}).get(PARAMS_METADATA, b"[]")))
            rows.extend(table.to_pylist())
        return rows, params

    def finished(self) -> dict:
        """``{key: success}`` of every case stored (the latest row of a key)."""
        rows, _ = self._read_parts(columns=["key", "success"])
        return {row["key"]: bool(row["success"]) for row in rows}

    def write_chunk(self, rows: list[dict], params=()) -> pathlib.Path | None:
        """Write ``rows`` as one new chunk, atomically; returns its path."""
        if not rows:
            return None
        import pyarrow as pa
        import pyarrow.parquet as pq

        from .. import _atomic

        names: dict[str, None] = {}
        for row in rows:
            names.update(dict.fromkeys(row))
        arrays = {}
        for name in names:
            values, kind = coerce([row.get(name) for row in rows])
            arrays[name] = pa.array(values, type=pa.null() if kind == "null" else None)
        table = pa.table(arrays).replace_schema_metadata({PARAMS_METADATA: json.dumps(sorted(set(params)))})
        self._seq += 1
        path = self.path / f"{PART_PREFIX}{time.time_ns():020d}-{os.getpid()}-{self._seq:06d}{PART_SUFFIX}"
        with self._writing("a chunk of results"), _atomic.write_file(path, "wb") as fh:
            pq.write_table(table, fh)
        return path

    def _writing(self, what: str):
        """An OSError while writing (a full disk, a folder gone) as a one-line OutputError."""
        import contextlib

        from ..errors import OutputError

        @contextlib.contextmanager
        def guard():
            try:
                yield
            except OSError as exc:
                raise OutputError(f"store '{self.path}': {what} could not be written ({exc.strerror or exc}); the "
                                  "chunks written before are intact, and the study resumes from them") from None
        return guard()

    def write_trajectory(self, key: str, table) -> str:
        """Write a case's Solution table; returns its path relative to the store."""
        from .. import _atomic

        relative = f"{TRAJECTORIES}/{key}{PART_SUFFIX}"
        with self._writing(f"the trajectory of case {key}"):
            (self.path / TRAJECTORIES).mkdir(exist_ok=True)
            with _atomic.write_file(self.path / relative, "wb") as fh:
                table.to_parquet(fh, index=False)
        return relative

    def read(self, order: list[str] | None = None):
        """The table of the store (see :func:`table_of`)."""
        rows, params = self._read_parts()
        return table_of(rows, params, order)


def open_store(store):
    """A :class:`Store` for a path, a :class:`MemoryStore` for None (a store object as it is)."""
    if store is None:
        return MemoryStore()
    if isinstance(store, (Store, MemoryStore)):
        return store
    if not isinstance(store, (str, os.PathLike)):
        raise ParameterError(f"store must be a folder path (e.g. 'study.parquet') or None, got {type(store).__name__}")
    return Store(store)


def read_store(path):
    """Every case of the store at ``path`` as one pandas table, sorted by key (see the module notes).

    Parameters
    ----------
    path : path
        A store folder written by :func:`hevoc.sweep` or ``hevoc sweep --out``.

    Returns
    -------
    pandas.DataFrame
    """
    path = pathlib.Path(path)
    if not path.is_dir():
        raise ParameterError(f"store '{path}' does not exist (or is not a folder)")
    return Store(path).read()


def read_trajectory(store, key: str):
    """The Solution table of the case ``key`` of ``store`` (a sweep run with ``trajectories=True``)."""
    path = pathlib.Path(store) / TRAJECTORIES / f"{key}{PART_SUFFIX}"
    if not path.is_file():
        raise ParameterError(f"store '{store}' has no trajectory of case {key!r} (was it run with trajectories=True?)")
    import pandas as pd

    return pd.read_parquet(path)
