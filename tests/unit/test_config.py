"""Problem files and problem construction: every bad input gets a clear error."""

import pathlib

import pytest

import hevoc
from hevoc import InfeasibleProblemError, ParameterError, UnknownKeyError
from hevoc.cycles import Cycle

ROOT = pathlib.Path(__file__).resolve().parents[2]
ECOCAR = (ROOT / "problems" / "ecocar_phev.toml").read_text()


def variant(tmp_path, old, new):
    assert old in ECOCAR, old
    p = tmp_path / "variant.toml"
    p.write_text(ECOCAR.replace(old, new, 1))
    return p


def test_ecocar_file_holds_design_parameters():
    p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs")
    m = p.model
    assert m.ress.voc_nominal_V == pytest.approx(363.0)
    assert m.ress.resistance_ohm == pytest.approx(1.1)
    assert m.energy_J == 24.8e6
    assert (m.genset.m0_gps, m.genset.m1_gpJ, m.genset.power_max_W) == (0.15, 1e-4, 95e3)
    assert (p.zeta_min, p.zeta_max, p.zeta_initial) == (0.32, 0.38, 0.35)
    cd = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cd")
    assert (cd.zeta_min, cd.zeta_max, cd.zeta_initial) == (0.3, 0.9, 0.9)
    # the plug-in terminal co-state magnitude E C_elec / (Q_lhv C_fuel), DESIGN.md 4
    k = cd.formulation.prices.grams_per_full_battery(m.energy_J, m.fuel_density_kgpL)
    assert k == pytest.approx(821.80, abs=0.01)


def test_every_key_of_the_file_says_where_it_comes_from():
    for line in ECOCAR.splitlines():
        s = line.strip()
        if "=" in s and not s.startswith("#") and not s.startswith("name") and not s.startswith("description"):
            assert "#" in line, f"undocumented value: {line}"


@pytest.mark.parametrize(
    "old, new, match",
    [
        ("mass_kg = 1900.0", "mas_kg = 1900.0", r"unknown key 'mas_kg'.*\[vehicle\].*did you mean 'mass_kg'"),
        ("[genset]", "[gen_set]", r"unknown key 'gen_set'.*did you mean 'genset'"),
        ("m1_gpJ = 1.0e-4", "m1_gpj = 1.0e-4", r"did you mean 'm1_gpJ'"),
        ("zeta_initial = 0.35            # seed 4.7.5; and", "zeta_init = 0.35  # and", r"did you mean 'zeta_initial'"),
    ],
)
def test_unknown_keys_name_the_nearest_valid_key(tmp_path, old, new, match):
    with pytest.raises(UnknownKeyError, match=match):
        hevoc.load_problem(variant(tmp_path, old, new), cycle="udds", mode="cs")


@pytest.mark.parametrize(
    "old, new, match",
    [
        ("mass_kg = 1900.0", "mass_kg = 0.0", r"\[vehicle\] mass_kg = 0.0: out of range; valid: a number > 0, in kg"),
        ("energy_J = 24.8e6", "energy_J = -1.0", r"\[battery\] energy_J = -1.0: out of range; valid: a number > 0"),
        ("cell_capacity_Ah = 19.6", "cell_capacity_Ah = 0", r"cell_capacity_Ah = 0: out of range; valid: a number > 0"),
        ("current_min_A = -120.0", "current_min_A = 120.0", r"current_min_A = 120.0: .* < 0, in A \(the charge limit"),
        ("current_max_A = 150.0", "current_max_A = -150.0", r"current_max_A = -150.0: .*\(the discharge limit"),
    ],
)
def test_bad_values(tmp_path, old, new, match):
    with pytest.raises(ParameterError, match=match):
        hevoc.load_problem(variant(tmp_path, old, new), cycle="udds", mode="cs")


def test_soe_bounds_and_initial_soe():
    with pytest.raises(ParameterError, match=r"0 <= zeta_min < zeta_max <= 1.*inverted"):
        hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs", zeta_min=0.38, zeta_max=0.32)
    with pytest.raises(ParameterError, match=r"zeta_initial=0.5 lies outside the SOE bounds \[0.32, 0.38\]"):
        hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs", zeta_initial=0.5)
    with pytest.raises(UnknownKeyError, match="did you mean 'zeta_min'"):
        hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs", zeta_mn=0.3)


def test_unknown_mode_and_problem():
    with pytest.raises(ParameterError, match=r"unknown mode 'CS'.*did you mean 'cs'"):
        hevoc.load_problem("ecocar_phev", cycle="udds", mode="CS")
    with pytest.raises(ParameterError, match=r"problem file 'ecocar' not found.*ecocar_phev"):
        hevoc.load_problem("ecocar", cycle="udds", mode="cs")


def test_infeasible_power_request_names_steps_and_shortfall(tmp_path):
    small = variant(tmp_path, "power_max_W = 95.0e3           #", "power_max_W = 60.0e3           #")
    with pytest.raises(InfeasibleProblemError, match=r"cannot deliver the power request at \d+ step\(s\).*shortfall"):
        hevoc.load_problem(small, cycle="us06", mode="cs")
    p = hevoc.load_problem(small, cycle="us06", mode="cd", cap_power=True)
    assert p.unmet_energy_J > 0


def test_unreachable_charge_sustaining_target(tmp_path):
    # a long climb with a 10 kW genset: even at full genset power the battery keeps discharging
    weak = variant(tmp_path, "power_max_W = 95.0e3           #", "power_max_W = 10.0e3           #")
    climb = Cycle("climb", time_s=list(range(601)), speed_mps=[20.0] * 601, grade_rad=[0.05] * 601)
    with pytest.raises(InfeasibleProblemError, match=r"charge-sustaining target zeta\(tf\) = 0.35 is out of reach"):
        hevoc.load_problem(weak, cycle=climb, mode="cs")


def test_a_long_descent_is_sustainable_with_the_brakes():
    # regeneration beyond what the battery should take goes to the friction brakes
    down = Cycle("descent", time_s=list(range(121)), speed_mps=[10.0] * 121, grade_rad=[-0.06] * 121)
    p = hevoc.load_problem("ecocar_phev", cycle=down, mode="cs")
    sol = hevoc.solve(p)
    assert sol.zeta_final == pytest.approx(0.35, abs=1e-8) and sol.brake_energy_J > 0


def test_solve_rejects_unknown_options():
    p = hevoc.load_problem("ecocar_phev", cycle="us06", mode="cs")
    with pytest.raises(UnknownKeyError, match="did you mean 'transcription'"):
        hevoc.solve(p, transcripton="radau")
    with pytest.raises(ParameterError, match="unknown method 'colocation'.*did you mean 'collocation'"):
        hevoc.solve(p, method="colocation")
    with pytest.raises(ParameterError, match="unknown transcription 'radua'.*did you mean 'radau'"):
        hevoc.solve(p, transcription="radua")
    with pytest.raises(ParameterError, match="Radau degree must be 1 to 5, got 6"):
        hevoc.solve(p, transcription="radau", degree=6)


def test_exception_hierarchy():
    assert issubclass(hevoc.ParameterError, hevoc.HevocError)
    assert issubclass(hevoc.ParameterError, ValueError)
    assert issubclass(hevoc.CycleError, ValueError)
    assert issubclass(hevoc.UnknownKeyError, KeyError)
    assert issubclass(hevoc.SolverError, RuntimeError)
    assert issubclass(hevoc.InfeasibleProblemError, hevoc.HevocError)


def test_zeta_full_is_checked():
    with pytest.raises(ParameterError, match="belongs to the plug-in cost of mode 'cd'"):
        hevoc.load_problem("ecocar_phev", cycle="udds", mode="cs", zeta_full=0.9)
    with pytest.raises(ParameterError, match=r"zeta_full = 5.0: out of range; valid: a number in \[0, 1\]"):
        hevoc.load_problem("ecocar_phev", cycle="udds", mode="cd", zeta_full=5.0)
    p = hevoc.load_problem("ecocar_phev", cycle="udds", mode="cd", zeta_full=0.95)
    assert p.formulation.zeta_full == 0.95


def test_numpy_integers_are_accepted_as_options():
    import numpy as np

    p = hevoc.load_problem("ecocar_phev", cycle="us06", mode="cs")
    assert hevoc.solve(p, transcription="radau", degree=np.int64(2)).success


def test_reachability_check_stays_inside_the_voc_table(tmp_path):
    """The extreme-policy check must not leave the SOE range (where a V_oc table is undefined)."""
    p = variant(tmp_path, "# A V_oc(zeta) table", "voc_table_soe = [0.0, 1.0]\nvoc_table_cell_V = [3.0, 3.6]\n#")
    prob = hevoc.load_problem(p, cycle="us06", mode="cs")
    assert prob.model.ress.voc_depends_on_soe
