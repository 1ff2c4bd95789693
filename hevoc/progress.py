"""Progress bars (tqdm) for the long operations: DP's recursions, comparisons, ECMS sweeps, results.

Shown where someone is watching: on a terminal's standard error, or in a Jupyter kernel (tqdm's
notebook bar where ipywidgets is installed, its text bar otherwise); never where nobody is (output
captured by the tests, redirected to a file, a CI log), with ``hevoc.settings.progress = False``,
``HEVOC_PROGRESS=0``, or the CLI's ``--quiet``. ``HEVOC_PROGRESS=1`` forces them on.

Examples
--------
>>> from hevoc.progress import progress
>>> with progress(3, "three steps") as bar:     # silent here (a doctest's output is captured)
...     for _ in range(3):
...         bar.update()
>>> bar.n
3
"""

from __future__ import annotations

import os
import sys

__all__ = ["progress", "progress_enabled"]

#: a bar appears once its operation has run this long (short operations print nothing)
_DELAY_S = 0.5


def progress_enabled() -> bool:
    """Whether progress bars are shown now (see the module docstring)."""
    from .settings import settings

    if settings.progress is not None:
        return bool(settings.progress)
    env = os.environ.get("HEVOC_PROGRESS")
    if env in ("0", "1"):
        return env == "1"
    if "ipykernel" in sys.modules and type(sys.stderr).__module__.startswith("ipykernel"):
        return True
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


class _Silent:
    """The bar's interface, drawing nothing (counts, so callers may read ``n``)."""

    def __init__(self, total):
        self.total, self.n = total, 0

    def update(self, n: int = 1) -> None:
        self.n += n

    def set_postfix_str(self, text: str = "", refresh: bool = True) -> None:
        pass

    def set_description_str(self, text: str = "", refresh: bool = True) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def progress(total: int, desc: str, *, unit: str = "step", enabled: bool | None = None, leave: bool = False):
    """A progress bar over ``total`` units (a tqdm bar, or a silent stand-in when bars are off).

    Parameters
    ----------
    total : int
    desc : str
        What is being done (``"DP backward"``).
    unit : str
    enabled : bool, optional
        Force on or off; by default :func:`progress_enabled`.
    leave : bool
        Keep the finished bar on screen (False: it clears itself, leaving the output as it was).

    A bar appears only once the operation has run for half a second (``_DELAY_S``): short ones
    print nothing.
    """
    if not (progress_enabled() if enabled is None else enabled):
        return _Silent(total)
    if "ipykernel" in sys.modules:
        from tqdm.auto import tqdm
    else:
        from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit=unit, leave=leave, file=sys.stderr, dynamic_ncols=True,
                mininterval=0.25, delay=_DELAY_S)
