"""The data of the P2 parallel hybrid (DynaProg's published example on ADVISOR components).

The packaged copy ``hevoc/data/p2/data.json`` (origin and checksums in
``hevoc/data/p2/ORIGIN.md``) holds every number of the model in SI units, each block with its
source; ``hevoc/data/p2/udds.csv`` is the UDDS trace that came with it.

Examples
--------
>>> d = load()
>>> d["gearbox"]["base_ratios"][0], d["battery"]["capacity_Ah"]
(3.25, 25.0)
>>> cycle().n_steps
1369
"""

from __future__ import annotations

import copy
import functools
import json
import pathlib

__all__ = ["DATA_DIR", "load", "cycle"]

#: the folder of the packaged data
DATA_DIR = pathlib.Path(__file__).resolve().parent.parent / "data" / "p2"


@functools.lru_cache(maxsize=1)
def _read() -> dict:
    return json.loads((DATA_DIR / "data.json").read_text())


def load() -> dict:
    """The parsed ``data.json`` (a fresh copy: edit it freely)."""
    return copy.deepcopy(_read())


def cycle():
    """The UDDS trace of the data (1370 samples at 1 s) as a :class:`hevoc.cycles.Cycle`: the
    speeds of ``data.json`` (``speed_kmh / 3.6`` of the example's ``UDDS.mat``, exactly;
    ``udds.csv`` prints them to 6 decimals, 4e-15 m/s off)."""
    import numpy as np

    from ..cycles import Cycle

    c = _read()["drive_cycle"]
    return Cycle(name="udds_p2", time_s=np.array(c["time_s"], dtype=float), speed_mps=np.array(c["speed_mps"], dtype=float))
