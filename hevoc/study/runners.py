"""Where a study's cases run: in this process, on a local pool of processes, or on a Dask cluster.

Every runner has one method, ``run(fn, cases)``: an iterator of ``(case, result)`` as cases finish
(in any order), ``result`` being ``fn(case)`` or a :class:`Lost` when the case could not be run
(its worker died more often than the retries allow, the cluster went away): a lost case is not
stored, and the next run of the study runs it again. A case that *fails* (an infeasible problem, a
solver that does not converge) is not lost: :func:`hevoc.study.worker.run_case` returns its row.

- :class:`SerialRunner`: one case after the other in this process (``workers=1``).
- :class:`ProcessRunner` (the default): a pool of ``workers`` processes on this machine, by default
  one per usable core (:func:`hevoc._threads.usable_threads`: ``hevoc.settings.threads``,
  ``HEVOC_THREADS``, else the CPUs this process may run on). Each worker runs one thread for
  numba and OpenMP (:func:`hevoc.study.worker.configure_process`), so two workers on two cores do
  not oversubscribe them. Processes are started fresh (``spawn``): a script that runs a study
  must guard it by ``if __name__ == "__main__":``. A worker that dies (killed, out of memory) breaks
  the pool: a new pool runs the cases not finished, up to ``retries`` times.
- :class:`DaskRunner`: each case one task of a ``dask.distributed`` client (``client=``, or a
  scheduler's address), submitted with ``retries`` (Dask reruns a task that raised); a worker that
  dies mid-task is handled by the scheduler, which reruns its tasks elsewhere up to
  ``distributed.scheduler.allowed-failures`` times (3 by default) before it reports them lost.
  Each worker process is set to one numba/OpenMP thread per task thread when it runs its first case.
"""

from __future__ import annotations

import dataclasses

from .._checks import positive_int
from ..errors import ParameterError

__all__ = ["Lost", "SerialRunner", "ProcessRunner", "DaskRunner", "make_runner"]


@dataclasses.dataclass(frozen=True)
class Lost:
    """A case that could not be run (not a failed case: it has no row), and why."""

    reason: str


class SerialRunner:
    """Each case in this process, one after the other (a method's own progress bars off: the study's
    bar is the one shown)."""

    workers = 1
    description = "this process"

    def run(self, fn, cases):
        from ..settings import settings

        for case in cases:
            with settings.override(progress=False):
                result = fn(case)
            yield case, result

    def close(self) -> None:
        pass


def _start_worker(threads: int) -> None:
    """A local pool's worker process: one thread, and Ctrl-C as Python's ``KeyboardInterrupt`` (the
    case under way stops; the study, interrupted too, keeps what had finished), whatever handler
    importing the package installed for the command line."""
    import signal

    from .worker import configure_process

    signal.signal(signal.SIGINT, signal.default_int_handler)
    configure_process(threads)


class ProcessRunner:
    """A pool of ``workers`` local processes (see the module notes)."""

    def __init__(self, workers: int | None = None, retries: int = 2):
        from .._threads import usable_threads

        self.workers = usable_threads() if workers is None else positive_int(workers, "workers")
        self.retries = _retries(retries)
        self.description = f"{self.workers} local processes"

    def _pool(self):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        return ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_start_worker, initargs=(1,))

    def run(self, fn, cases):
        from concurrent.futures import as_completed
        from concurrent.futures.process import BrokenProcessPool

        pending = list(cases)
        breaks = 0
        while pending:
            pool = self._pool()
            finished = set()
            broken = None
            try:
                futures = {pool.submit(fn, case): case for case in pending}
                for future in as_completed(futures):
                    case = futures[future]
                    try:
                        result = future.result()
                    except BrokenProcessPool as exc:
                        broken = exc
                        continue
                    except KeyboardInterrupt:
                        raise
                    except Exception as exc:  # noqa: BLE001 - the case's result could not come back
                        result = Lost(f"{type(exc).__name__}: {exc}")
                    finished.add(case.key)
                    yield case, result
            finally:
                pool.shutdown(wait=broken is None, cancel_futures=True)
            pending = [case for case in pending if case.key not in finished]
            if broken is None:
                break
            breaks += 1
            if breaks > self.retries:
                for case in pending:
                    yield case, Lost(f"a worker process died and broke the pool {breaks} time(s), more than "
                                     f"retries={self.retries} allow ({broken})")
                return

    def close(self) -> None:
        pass


class DaskRunner:
    """Each case one task of a Dask client (see the module notes).

    Parameters
    ----------
    client : distributed.Client, optional
    scheduler : str, optional
        A scheduler's address (``tcp://host:8786``), to connect to when no client is given (the
        connection is closed at the end).
    retries : int
        Dask's retries of a task that raised.
    threads : int
        numba/OpenMP threads of each worker process (1: one per task thread).
    """

    def __init__(self, client=None, scheduler: str | None = None, retries: int = 2, threads: int = 1):
        self.retries = _retries(retries)
        self.threads = positive_int(threads, "threads")
        self._own = client is None
        if client is None:
            client = _connect(scheduler)
        self.client = client
        self.description = f"Dask scheduler {getattr(client.scheduler, 'address', '?')}"
        try:
            self.workers = len(client.scheduler_info().get("workers", {}))
        except Exception:  # noqa: BLE001 - only informative
            self.workers = None

    def run(self, fn, cases):
        from distributed import as_completed

        by_key = {}
        futures = []
        for case in cases:
            future = self.client.submit(_dask_task, fn, case, self.threads, key=f"hevoc-case-{case.key}",
                                        retries=self.retries, pure=False)
            by_key[future.key] = case
            futures.append(future)
        done = set()
        try:
            for future in as_completed(futures):
                case = by_key[future.key]
                try:
                    result = future.result()
                except KeyboardInterrupt:
                    raise
                except Exception as exc:  # noqa: BLE001 - a KilledWorker, a lost connection: not the case's failure
                    result = Lost(f"{type(exc).__name__}: {' '.join(str(exc).split())[:500]}")
                done.add(future.key)
                future.release()
                yield case, result
        finally:
            rest = [f for f in futures if f.key not in done]
            if rest:
                try:
                    self.client.cancel(rest)
                except Exception:  # noqa: BLE001 - the cluster may be gone already
                    pass

    def close(self) -> None:
        if self._own:
            self.client.close()


def _dask_task(fn, case, threads):
    from .worker import configure_process

    configure_process(threads)
    return fn(case)


def _connect(scheduler):
    if not scheduler or not isinstance(scheduler, str):
        raise ParameterError(f"a Dask scheduler's address is a string like 'tcp://host:8786', got {scheduler!r}")
    try:
        from distributed import Client
    except ImportError:
        raise ParameterError("--scheduler / client= need dask.distributed: pip install 'dask[distributed]'") from None
    try:
        return Client(scheduler, timeout="10s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise ParameterError(f"cannot reach the Dask scheduler at {scheduler!r} ({' '.join(str(exc).split())[:300]}); "
                             "start one (dask scheduler, or a dask-jobqueue cluster) and give its address") from None


def _retries(value) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ParameterError(f"retries must be an integer >= 0, got {value!r}")
    return value


def make_runner(client=None, scheduler: str | None = None, workers: int | None = None, retries: int = 2):
    """The runner of a study: Dask for ``client`` or ``scheduler``, this process for ``workers=1``,
    else a local pool of ``workers`` processes (all usable cores by default)."""
    if client is not None and scheduler is not None:
        raise ParameterError("give client= or scheduler=, not both")
    if (client is not None or scheduler is not None) and workers is not None:
        raise ParameterError("workers= is the size of the local pool; a Dask cluster has its own workers (give "
                             "client=/scheduler= or workers=, not both)")
    if client is not None or scheduler is not None:
        return DaskRunner(client, scheduler, retries)
    if workers is not None and positive_int(workers, "workers") == 1:
        return SerialRunner()
    return ProcessRunner(workers, retries)
