"""``hevoc.sweep``: a design study, the factorial of parameters, cycles, modes and methods, one
solve per case, on this machine's cores or a Dask cluster, into a Parquet store that resumes.

The loop: build and check every case (:func:`hevoc.study.cases.build_cases`; a bad name or value is
an error before anything runs), skip those the store already holds (by key), run the rest on the
runner (:mod:`hevoc.study.runners`), and write finished rows in chunks (:mod:`hevoc.study.store`:
every ``chunk_size`` cases or ``flush_s`` seconds, and whatever is finished when the study stops,
by an error or Ctrl-C). A case that fails is a row like any other (``success`` False, its status
and error). The table returned holds the study's cases in the factorial's order.
"""

from __future__ import annotations

import dataclasses
import time
import warnings

__all__ = ["SweepResult", "run_sweep", "sweep"]

#: cases per chunk file by default, and the longest a finished case waits in memory
CHUNK_SIZE = 16
FLUSH_S = 60.0


@dataclasses.dataclass
class SweepResult:
    """What a study did.

    Attributes
    ----------
    table : pandas.DataFrame
        One row per case of the study, in the factorial's order (see :func:`sweep`).
    store : pathlib.Path or None
    cases : int
        Cases in the study.
    ran : int
        Cases solved by this run (the others were in the store already).
    skipped : int
    failed : int
        Cases of the table whose ``success`` is False (this run's or an earlier one's).
    lost : dict
        ``{key: reason}`` of cases that could not be run (workers that died beyond the retries):
        not stored, run again by the next run of the study.
    runner : str
        Where the cases ran.
    wall_s : float
    """

    table: object
    store: object
    cases: int
    ran: int
    skipped: int
    failed: int
    lost: dict
    runner: str
    wall_s: float

    def summary(self) -> dict:
        """The counts as plain values (the CLI's ``--json``)."""
        failures = self.table.loc[~self.table["success"].astype(bool)] if len(self.table) else self.table
        return {
            "store": None if self.store is None else str(self.store),
            "cases": self.cases, "ran": self.ran, "skipped": self.skipped, "failed": self.failed,
            "lost": len(self.lost), "runner": self.runner, "wall_s": self.wall_s,
            "failures": [{"key": r["key"], "status": r.get("status"), "error": r.get("error")}
                         for r in failures.to_dict("records")],
            "lost_cases": [{"key": k, "reason": v} for k, v in self.lost.items()],
        }


def run_sweep(problem, params=None, cycles=None, modes=None, methods=None, *, cases=None, options=None,
              store=None, client=None, scheduler: str | None = None, workers: int | None = None,
              retries: int = 2, trajectories: bool = False, cap_power: bool | None = None,
              rerun_failed: bool = False, chunk_size: int = CHUNK_SIZE, flush_s: float = FLUSH_S,
              runner=None, sensitivities=None) -> SweepResult:
    """:func:`sweep`, returning the :class:`SweepResult` (counts, lost cases) around the table.

    ``runner`` (an object with ``run(fn, cases)`` and ``close()``, :mod:`hevoc.study.runners`)
    replaces the one ``client``, ``scheduler`` and ``workers`` choose.
    """
    from .._checks import positive, positive_int
    from ..progress import progress
    from .cases import build_cases
    from .runners import Lost, make_runner
    from .store import open_store
    from .worker import run_case

    t0 = time.perf_counter()
    chunk_size = positive_int(chunk_size, "chunk_size")
    flush_s = positive(flush_s, "flush_s")
    if workers is not None:
        positive_int(workers, "workers")
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        from ..errors import ParameterError

        raise ParameterError(f"retries must be an integer >= 0, got {retries!r}")
    study = build_cases(problem, params, cycles, modes, methods, cases=cases, options=options,
                        cap_power=cap_power, trajectories=trajectories, sensitivities=sensitivities)
    st = open_store(store)
    if trajectories and st.path is None:
        from ..errors import ParameterError

        raise ParameterError("trajectories=True writes each case's table into the store: give store='study.parquet'")
    done = st.finished()
    todo = [c for c in study if c.key not in done or (rerun_failed and not done[c.key])]
    if runner is None:
        runner = make_runner(client, scheduler, workers, retries) if todo else None
    params_of = sorted({name for case in study for name in case.params})
    lost, buffer, ran, failures = {}, [], 0, 0
    flushed = time.monotonic()
    bar = progress(len(todo), "sweep", unit="case")
    results = runner.run(run_case, todo) if todo else iter(())
    try:
        for case, result in results:
            if isinstance(result, Lost):
                lost[case.key] = result.reason
                continue
            if result.trajectory is not None:
                result.row["trajectory"] = st.write_trajectory(case.key, result.trajectory)
            buffer.append(result.row)
            ran += 1
            failures += not result.row.get("success")
            if failures:
                bar.set_postfix_str(f"{failures} failed", refresh=False)
            bar.update()
            if len(buffer) >= chunk_size or time.monotonic() - flushed >= flush_s:
                st.write_chunk(buffer, params_of)
                buffer, flushed = [], time.monotonic()
    finally:
        try:
            if buffer:  # also on Ctrl-C or an error: what finished is kept
                st.write_chunk(buffer, params_of)
        finally:
            close = getattr(results, "close", None)
            if close is not None:
                close()
            if runner is not None:
                runner.close()
            bar.close()
    table = st.read(order=[c.key for c in study])
    failed = int((~table["success"].astype(bool)).sum()) if len(table) else 0
    if lost:
        warnings.warn(f"{len(lost)} case(s) could not be run ({next(iter(lost.values()))}); they are not stored: "
                      "run the study again to run them", RuntimeWarning, stacklevel=2)
    result = SweepResult(table, st.path, len(study), ran, len(study) - len(todo), failed, lost,
                         getattr(runner, "description", "nothing to run"), time.perf_counter() - t0)
    table.attrs["sweep"] = {k: v for k, v in result.summary().items() if k not in ("failures", "lost_cases")}
    return result


def sweep(problem, params=None, cycles=None, modes=None, methods=None, *, cases=None, options=None, store=None,
          client=None, scheduler: str | None = None, workers: int | None = None, retries: int = 2,
          trajectories: bool = False, cap_power: bool | None = None, rerun_failed: bool = False,
          chunk_size: int = CHUNK_SIZE, sensitivities=None):
    """Solve a problem over the factorial of parameter values, cycles, modes and methods.

    Each case is one solve (:func:`hevoc.load_problem` with the case's parameters, then
    :func:`hevoc.solve`), run on this machine's cores (a pool of processes, one per usable core), or
    on a Dask cluster with ``client=`` / ``scheduler=``. With a ``store`` the results go to a folder
    of Parquet chunks, written as cases finish; a study run again skips the cases the store holds
    (by their key: a hash of the case's inputs and hevoc's version), so an interrupted study resumes
    where it stopped, and a larger grid runs only its new cases.

    Parameters
    ----------
    problem : str, path or Problem
        A problem name (``"ecocar_phev"``) or ``.toml`` path, or a problem loaded by
        :func:`hevoc.load_problem` (its cycle, mode, parameters and overrides are the defaults).
    params : mapping, optional
        ``{dotted name: list of values}`` (``hevoc.parameters(name)`` lists the names), e.g.
        ``{"battery.energy_J": [10e6, 20e6, 30e6], "genset.power_max_W": [80e3, 95e3]}``.
        :func:`hevoc.study.parse_values` reads ``"10e6:40e6:7"``.
    cycles : list, optional
        One cycle per entry: a built-in name, a CSV path, a :class:`~hevoc.cycles.Cycle`, or a list
        (a composite). Default: the problem's (``udds`` for a name).
    modes : list of str, optional
        Default: the problem's (``cs`` for a name).
    methods : list of str, optional
        Default ``["collocation"]``.
    cases : list of mappings, optional
        Explicit cases instead of the factorial: ``[{"battery.energy_J": 20e6, "cycle": "us06",
        "mode": "cs", "method": "dp", "options": {"grid_soe": 301}}, ...]``; what a case leaves out
        is the default.
    options : mapping, optional
        ``{method: {name: value}}``, keywords of :func:`hevoc.solve` (``{"dp": {"grid_soe": 301}}``).
    store : path, optional
        A folder (``"study.parquet"``; created if missing) for the results, read back by
        :func:`hevoc.study.read_store`. None: the study stays in memory.
    client : distributed.Client, optional
        Run each case as a task of this Dask client.
    scheduler : str, optional
        A Dask scheduler's address to connect to (``"tcp://host:8786"``).
    workers : int, optional
        Processes of the local pool (default: every usable core, ``hevoc.settings.threads`` or the
        CPUs available); 1 runs the cases in this process.
    retries : int
        Retries of a case whose worker died (local pool: new pools; Dask: the task's retries).
    trajectories : bool
        Also store each case's Solution table (``trajectories/<key>.parquet`` in the store; the row's
        ``trajectory`` column; :func:`hevoc.study.read_trajectory`).
    cap_power : bool, optional
        :func:`hevoc.load_problem`'s ``cap_power`` (default: the problem's, else False).
    rerun_failed : bool
        Run again the cases the store holds as failed (their new row replaces the old).
    chunk_size : int
        Finished cases per chunk file.
    sensitivities : list of str, optional
        Dotted parameters: each collocation case's row also holds the derivatives of its optimum
        (:func:`hevoc.sensitivity`, from the NLP's KKT system at the solution: ``dcost_g/d<name>``,
        ``dzeta_final/d<name>``, ``dfuel_g/d<name>``, ...), ``sensitivity_one_sided`` and
        ``sensitivity_error`` (why a case has none; its other figures stay).

    Returns
    -------
    pandas.DataFrame
        One row per case, in the factorial's order (parameters in the order given, then cycles,
        modes, methods): ``key``; a column per parameter; ``cycle, mode, method``; ``success``,
        ``status`` (the solver's, or the error's type for a case that raised), ``error`` (the
        message; None where it succeeded); every scalar of the Solution (``fuel_g``,
        ``fuel_corrected_g``, ``cost_g``, ``zeta_final``, ``lambda0_g``, ``iterations``, ...; nested
        figures by dotted names: ``diagnostics.transcription``, ``options.tol``); ``wall_s`` and
        ``cpu_s`` of the whole case, ``host``, ``hevoc_version``. ``table.attrs["sweep"]`` holds the
        counts (cases, ran, skipped, failed, lost). :func:`hevoc.study.volatile_columns` names the
        columns that change from run to run (timings, host).

    Examples
    --------
    >>> import hevoc
    >>> table = hevoc.sweep("ecocar_phev", params={"battery.energy_J": [20e6, 30e6]}, cycles=["us06"],
    ...                     workers=1)
    >>> table[["battery.energy_J", "cycle", "success"]].to_dict("list")
    {'battery.energy_J': [20000000.0, 30000000.0], 'cycle': ['us06', 'us06'], 'success': [True, True]}
    >>> bool(table["fuel_g"].iloc[1] < table["fuel_g"].iloc[0])   # a larger battery burns less fuel
    True
    """
    return run_sweep(problem, params, cycles, modes, methods, cases=cases, options=options, store=store,
                     client=client, scheduler=scheduler, workers=workers, retries=retries,
                     trajectories=trajectories, cap_power=cap_power, rerun_failed=rerun_failed,
                     chunk_size=chunk_size, sensitivities=sensitivities).table
