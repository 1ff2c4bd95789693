"""A Solution's table given as columns becomes a DataFrame when first read (pandas unloaded until
then); it pickles, copies and compares like one given as a DataFrame."""

import copy
import dataclasses
import pickle

import numpy as np
import pandas as pd

from hevoc.solution import Solution


def _columns():
    return {"t_s": np.array([0.0, 1.0, 2.0]), "zeta": np.array([0.35, 0.36, 0.35]),
            "P_ress_W": np.array([-1e3, 1e3, np.nan])}


def test_columns_become_the_same_dataframe_in_their_order():
    sol = Solution(table=_columns(), scalars={"fuel_g": 1.5})
    assert "table" not in vars(sol)
    t = sol.table
    assert isinstance(t, pd.DataFrame) and list(t.columns) == ["t_s", "zeta", "P_ress_W"]
    pd.testing.assert_frame_equal(t, pd.DataFrame(_columns()))
    assert sol.table is t  # built once
    t.loc[0, "zeta"] = 0.3  # edits of the table are kept
    assert sol.table.loc[0, "zeta"] == 0.3 and sol.fuel_g == 1.5


def test_lazy_table_pickles_copies_and_compares():
    sol = Solution(table=_columns(), scalars={"fuel_g": 1.5})
    back = pickle.loads(pickle.dumps(sol))
    pd.testing.assert_frame_equal(back.table, pd.DataFrame(_columns()))
    other = dataclasses.replace(Solution(table=_columns(), scalars={"fuel_g": 1.5}))
    assert isinstance(vars(other)["table"], pd.DataFrame)
    pd.testing.assert_frame_equal(copy.deepcopy(sol).table, other.table)
    assert Solution(table=pd.DataFrame(_columns()), scalars={}).table.shape == (3, 3)
