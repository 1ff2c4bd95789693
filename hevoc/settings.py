"""Run-time settings of hevoc in one object: the switches that change how a method computes, not
what it computes (the same optimum either way), with their environment variables.

``hevoc.settings`` is the one instance; change it for a block with :meth:`Settings.override`
(tests and benchmarks do), or set the attributes for the process.

Examples
--------
>>> import hevoc
>>> hevoc.settings.nlp_kernels
True
>>> with hevoc.settings.override(nlp_kernels=False):
...     hevoc.settings.nlp_kernels
False
>>> hevoc.settings.override(nlp_kernel=False)
Traceback (most recent call last):
...
hevoc.errors.UnknownKeyError: unknown key 'nlp_kernel' in hevoc.settings (did you mean 'nlp_kernels'?); valid keys: ...
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import pathlib

from ._checks import reject_unknown

__all__ = ["Settings", "settings"]


@dataclasses.dataclass
class Settings:
    """hevoc's run-time switches (see the module docstring).

    Attributes
    ----------
    nlp_kernels : bool
        One-state collocation on the cycle steps takes its NLP derivatives from per-interval kernels
        (:mod:`hevoc.collocation.kernel`); False: CasADi's derivatives of the mapped interval
        Function (the same NLP; the baseline of ``bench/bench_truck.py``).
    compile_from_intervals : int
        Meshes of at least this many intervals compile their NLP kernels to C (below, compiling
        would cost more than it saves: a fraction of a second per model, once per machine).
    compile_from_work : float
        Also compile the NLP kernels when the mesh's intervals times the kernels' CasADi instructions
        reach this: the trapezoidal EcoCAR kernels (228 instructions) stay in the virtual machine up
        to ~2,200 intervals, the 4-substep RK4 kernels of the truck (3,813) from ~130 (measured on
        the Approach, 1,200 steps, 30 iterations: 1.64 s CPU in the virtual machine, 0.44-0.6 s
        compiled; compiling them took 2.2 s once on the machine).
    compile_kernels : bool or None
        Compile kernels to C at all; None: unless ``HEVOC_COMPILE=0`` is set.
    cache_dir : path or None
        Where compiled libraries are kept; None: ``$HEVOC_CACHE_DIR`` or ``~/.cache/hevoc``.
    dp_compile_above : float
        The one-state DP's state-dependent path compiles the model into its numba loop above this
        many arc evaluations (grid x candidates x steps; measured: UDDS with a V_oc table at
        601 x 201, 1.7e8 arcs, 46 s in numpy, 28 s compiled; below ~2e7 compiling costs more).
    progress : bool or None
        Progress bars on long operations (:mod:`hevoc.progress`); None: on a terminal or in Jupyter
        unless ``HEVOC_PROGRESS=0`` (the CLI's ``--quiet`` sets False).
    threads : int or None
        Threads of numba's parallel kernels (the one-state DP, the compiled rollouts of PMP and the
        ECMS family; a cap on the general model's ``threads`` option); None: ``HEVOC_THREADS`` if
        set, else the CPUs this process may run on (``os.sched_getaffinity``, within a cgroup CPU
        quota: :func:`hevoc._threads.kernel_threads`); the tabulated DP path's walk runs on one
        thread unless this or ``HEVOC_THREADS`` is set. Waiting threads sleep rather than spin
        (``OMP_WAIT_POLICY=PASSIVE``, set by ``import hevoc``), so a busy machine costs the DP
        little on either count (``bench/bench_threads.py``).
    dp_monotone : bool
        The one-state DP's separable path takes each backward step's minima by the monotone search
        of :mod:`hevoc.dp.loops` (exact where the cost-to-go is convex, the rows elsewhere searched
        in full; 8-15x fewer operations on the EcoCAR cycles); False: every row searched in full
        (the baseline of ``bench/bench_dp.py``).
    memory_limit_MB : float or None
        The memory a method's estimated tables or mesh may take (:mod:`hevoc._memory`: DP grids,
        collocation meshes, checked before allocating); None: what the machine has available when
        the method starts (MemAvailable, a cgroup limit, ``ulimit -v``).
    """

    nlp_kernels: bool = True
    compile_from_intervals: int = 2000
    compile_from_work: float = 5e5
    compile_kernels: bool | None = None
    cache_dir: str | None = None
    dp_compile_above: float = 2e7
    progress: bool | None = None
    threads: int | None = None
    dp_monotone: bool = True
    memory_limit_MB: float | None = None

    @property
    def compiling(self) -> bool:
        """Whether kernels are compiled to C (the setting, else the environment)."""
        if self.compile_kernels is not None:
            return bool(self.compile_kernels)
        return os.environ.get("HEVOC_COMPILE", "1") != "0"

    @property
    def cache_path(self) -> pathlib.Path:
        """The cache folder of compiled libraries (the setting, else the environment, else home)."""
        if self.cache_dir is not None:
            return pathlib.Path(self.cache_dir)
        env = os.environ.get("HEVOC_CACHE_DIR")
        return pathlib.Path(env) if env else pathlib.Path.home() / ".cache" / "hevoc"

    def override(self, **changes):
        """Change settings for a ``with`` block (restored after, also on an error); an unknown
        name is rejected at once, with the nearest valid one."""
        reject_unknown(changes, [f.name for f in dataclasses.fields(self)], "hevoc.settings")
        return self._changed(changes)

    @contextlib.contextmanager
    def _changed(self, changes):
        saved = {k: getattr(self, k) for k in changes}
        for k, v in changes.items():
            setattr(self, k, v)
        try:
            yield self
        finally:
            for k, v in saved.items():
                setattr(self, k, v)


#: the settings of this process
settings = Settings()
