"""Typed options: one class per method, the function's keywords and defaults the same as the class's,
validated on construction, recorded by every Solution, reachable from the command line."""

from __future__ import annotations

import dataclasses
import inspect

import pytest

import hevoc
from hevoc.errors import ParameterError, UnknownKeyError
from hevoc.options import OPTIONS, DPOptions, cli_fields
from hevoc.solve import METHODS, ocp_methods


def _functions():
    ocp = ocp_methods()  # imports every method (one may register its options class)
    for (kind, method), cls in list(OPTIONS.items()):
        fn = (METHODS if kind == "series" else ocp)[method]
        yield kind, method, cls, fn


CASES = list(_functions())


@pytest.mark.parametrize("kind, method, cls, fn", CASES, ids=[f"{k}-{m}" for k, m, _, _ in CASES])
def test_function_keywords_are_the_options_fields(kind, method, cls, fn):
    assert fn.options_class is cls
    params = {n: p for n, p in inspect.signature(inspect.unwrap(fn)).parameters.items() if p.kind == p.KEYWORD_ONLY}
    fields = {f.name: f for f in dataclasses.fields(cls)}
    assert list(params) == list(fields), method
    for name, p in params.items():
        assert p.default == fields[name].default, (method, name)


def test_validation_on_construction_names_the_value():
    with pytest.raises(ParameterError, match="grid_soe must be an integer >= 3, got 2"):
        DPOptions(grid_soe=2)
    with pytest.raises(ParameterError, match="unknown transcription 'radua'.*did you mean 'radau'"):
        hevoc.options.CollocationOptions(transcription="radua")
    with pytest.raises(UnknownKeyError, match="did you mean 'grid_soe'"):
        DPOptions.from_kwargs({"grid_sce": 3})


def test_solutions_record_their_options_and_solve_takes_the_object():
    p = hevoc.load_problem("ecocar_phev", cycle=hevoc.cycles.load("us06").head(120), mode="free")
    sol = hevoc.solve(p, method="dp", options=DPOptions(grid_soe=101, grid_control=51))
    assert sol.options == DPOptions(grid_soe=101, grid_control=51)
    assert sol.summary()["options"] == {"method": "dp", "grid_soe": 101, "grid_control": 51, "quiet": None}
    with pytest.raises(ParameterError, match="must be a DPOptions"):
        hevoc.solve(p, method="dp", options=hevoc.options.PMPOptions())
    with pytest.raises(ParameterError, match="not both"):
        hevoc.solve(p, method="dp", options=DPOptions(), grid_soe=3)


def test_every_cli_field_is_a_flag():
    from hevoc.cli import _parser

    flags = {a.dest for a in _parser()._subparsers._group_actions[0].choices["solve"]._actions}
    missing = [name for name in cli_fields() if name not in flags]
    assert not missing
