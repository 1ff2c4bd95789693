"""The transcription of a name: ``solve_collocation``'s ``transcription=`` and mesh options to a
transcription object (:mod:`~hevoc.collocation.trapezoidal`, :mod:`~hevoc.collocation.rk4`,
:mod:`~hevoc.collocation.radau`) on its mesh (:mod:`~hevoc.collocation.mesh`).

Examples
--------
>>> import hevoc
>>> p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
>>> [type(make_transcription(p, name)).__name__ for name in TRANSCRIPTIONS]
['Trapezoidal', 'Radau', 'RK4', 'Trapezoidal']
>>> type(make_transcription(p, "trapezoidal", steps_per_interval=3)).__name__
'CoarseTrapezoidal'
"""

from __future__ import annotations

from ..errors import ParameterError
from .mesh import CoarseMesh, StepMesh
from .radau import Radau
from .rk4 import RK4
from .trapezoidal import CoarseTrapezoidal, Trapezoidal

__all__ = ["TRANSCRIPTIONS", "make_transcription"]

TRANSCRIPTIONS = ("trapezoidal", "radau", "rk4", "auto")


def make_transcription(problem, name: str, degree: int = 3, intervals_per_step: int = 1,
                       steps_per_interval: int = 1):
    """The transcription ``name`` of ``problem`` (``"auto"``: trapezoidal when the rates do not
    depend on the SOE, else rk4); ``degree`` is the Radau degree."""
    if name == "auto":
        name = "rk4" if problem.structure.rates_depend_on_soe else "trapezoidal"
    if name not in TRANSCRIPTIONS:
        raise ParameterError(f"unknown transcription '{name}'; valid: {', '.join(TRANSCRIPTIONS)}")
    if steps_per_interval > 1:
        if name != "trapezoidal":
            raise ParameterError(
                "steps_per_interval > 1 (a mesh coarser than the cycle steps) is available "
                f"for the trapezoidal transcription only (got '{name}'): a Radau "
                "polynomial or an RK4 step cannot span a control switch. Use "
                "transcription='trapezoidal' or steps_per_interval=1"
            )
        if intervals_per_step > 1:
            raise ParameterError("give intervals_per_step or steps_per_interval, not both > 1")
        return CoarseTrapezoidal(problem, CoarseMesh(problem, steps_per_interval))
    mesh = StepMesh(problem, intervals_per_step)
    if name == "radau":
        return Radau(problem, mesh, degree)
    return RK4(problem, mesh) if name == "rk4" else Trapezoidal(problem, mesh)
