"""Design studies: many solves of one problem over parameters, cycles, modes and methods.

:func:`hevoc.sweep` (``hevoc sweep`` on the command line) runs the full factorial (or a list of
cases), each case one solve, on a local pool of processes (every usable core, nothing to set up) or
on a Dask cluster (``client=``, ``--scheduler ADDRESS``), into a Parquet store that an interrupted
study resumes from. The modules:

- :mod:`hevoc.study.cases`: the cases and their keys (a hash of the inputs and hevoc's version);
  ``START:STOP:COUNT`` and comma lists (:func:`parse_values`).
- :mod:`hevoc.study.worker`: one case, solved where a worker runs it, as one row.
- :mod:`hevoc.study.runners`: this process, a local process pool, a Dask client.
- :mod:`hevoc.study.store`: the folder of Parquet chunks, each written atomically; reading it back
  (:func:`read_store`, :func:`read_trajectory`, :func:`volatile_columns`).
- :mod:`hevoc.study.sweep`: the loop (:func:`sweep`, :func:`run_sweep`).

dask is imported only by a study on a Dask cluster; the Parquet files are read and written with pyarrow.
"""

from .cases import parse_values
from .store import read_store, read_trajectory, volatile_columns
from .sweep import SweepResult, run_sweep, sweep

__all__ = ["sweep", "run_sweep", "SweepResult", "parse_values", "read_store", "read_trajectory", "volatile_columns"]
