"""Edge cases with known answers: lossless battery, one-step and non-uniform cycles, finer Radau meshes."""

import numpy as np
import pytest

import hevoc
from hevoc.config import build_model, read_problem_file
from hevoc.cycles import Cycle


def ecocar(**battery):
    data = read_problem_file("ecocar_phev")
    data["battery"] = dict(data["battery"], **battery)
    return build_model(data)


def test_lossless_battery_costate_is_minus_m1_E():
    """R = 0: eps = 1, so storing a joule saves exactly m1 grams: lambda = -m1 E = -2480 g."""
    model = ecocar(cell_resistance_ohm=0.0)
    p = hevoc.Problem(model, hevoc.cycles.load("udds"), hevoc.ChargeSustaining(),
                      zeta_min=0.32, zeta_max=0.38, zeta_initial=0.35)
    sol = hevoc.solve(p)
    np.testing.assert_allclose(sol.table["lambda_g"], -1e-4 * 24.8e6, rtol=1e-7)


def test_one_step_cycle():
    cyc = Cycle("one", time_s=[0.0, 1.0], speed_mps=[0.0, 1.0])
    cd = hevoc.solve(hevoc.load_problem("ecocar_phev", cycle=cyc, mode="cd"))
    assert cd.lambda_final_g == pytest.approx(-821.80, abs=0.01)
    cs = hevoc.solve(hevoc.load_problem("ecocar_phev", cycle=cyc, mode="cs"))
    assert cs.zeta_final == pytest.approx(0.35, abs=1e-12)


def test_non_uniform_steps_collocation_and_dp_agree():
    udds = hevoc.cycles.load("udds")
    keep = np.r_[0:400, 400:800:2, 800:udds.time_s.size]  # 2 s steps in the middle
    cyc = Cycle("udds-mixed", udds.time_s[keep], udds.speed_mps[keep])
    p = hevoc.load_problem("ecocar_phev", cycle=cyc, mode="cs")
    col = hevoc.solve(p)
    dp = hevoc.solve(p, method="dp")
    assert col.success and dp.zeta_final == pytest.approx(0.35, abs=1e-10)
    assert 0 <= dp.fuel_g / col.fuel_g - 1 < 5e-4


def test_radau_with_finer_mesh_matches_one_interval_per_step():
    p = hevoc.load_problem("ecocar_phev", cycle="us06", mode="cs")
    a = hevoc.solve(p, transcription="radau", degree=3)
    b = hevoc.solve(p, transcription="radau", degree=2, intervals_per_step=2)
    assert b.fuel_g == pytest.approx(a.fuel_g, rel=1e-9)
    np.testing.assert_allclose(b.table["lambda_g"], a.table["lambda_g"], rtol=1e-6)


def test_regeneration_into_a_full_battery_goes_to_the_brakes():
    """Starting full (plug-in, zeta0 = zeta_max) on a cycle that begins by braking: the storage can
    take nothing, so the friction brakes take the regenerative power, and every method solves."""
    v = list(np.linspace(15.0, 0.0, 11)) + [0.0] * 10
    cyc = Cycle("brake-first", time_s=np.arange(len(v), dtype=float), speed_mps=v)
    p = hevoc.load_problem("ecocar_phev", cycle=cyc, mode="cd")
    for method in ("collocation", "dp"):
        sol = hevoc.solve(p, method=method)
        assert sol.brake_energy_J > 0.5 * np.sum(np.maximum(0.0, -p.road.P_em_W))  # most of it
        assert sol.table["zeta"].max() <= 0.9 + 1e-7
        assert sol.cost_g == pytest.approx(hevoc.solve(p).cost_g, rel=1e-3)
