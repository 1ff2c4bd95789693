"""Pontryagin's minimum principle on a general OCP (see :mod:`hevoc.ocp.pmp.solve`)."""

from .solve import CompiledRollout, SeparableRollout, analyse, solve_pmp

__all__ = ["solve_pmp", "analyse", "SeparableRollout", "CompiledRollout"]
