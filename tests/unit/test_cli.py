"""The command line: JSON keys, exit codes, one-line errors."""

import json

import pytest

from hevoc.cli import JSON_KEYS, main


def test_solve_json(capsys, tmp_path):
    out = tmp_path / "sol.csv"
    rc = main(["solve", "problems/ecocar_phev.toml", "--cycle", "us06", "--mode", "cs", "--json", "--out", str(out)])
    assert rc == 0
    data = json.loads(capsys.readouterr().out)
    for key in JSON_KEYS:
        assert key in data
    assert data["method"] == "collocation" and data["mode"] == "cs" and data["n_steps"] == 600
    assert data["status"] == "Solve_Succeeded"
    assert data["zeta_final"] == pytest.approx(0.35, abs=1e-8)
    assert out.exists() and out.read_text().startswith("t_s,zeta,P_ress_W,P_gen_W,P_req_W")


def test_user_error_is_one_line_on_stderr(capsys):
    rc = main(["solve", "problems/ecocar_phev.toml", "--cycle", "nope", "--mode", "cs"])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "unknown cycle 'nope'" in err and "Traceback" not in err
    rc = main(["solve", "problems/ecocar_phev.toml", "--cycle", "udds", "--mode", "xx"])
    assert rc == 2 and "unknown mode 'xx'" in capsys.readouterr().err


def test_solver_failure_exit_code(capsys, monkeypatch):
    import hevoc.cli as cli

    monkeypatch.setattr(cli, "_method_options", lambda args: {"max_iter": 1})
    rc = main(["solve", "problems/ecocar_phev.toml", "--cycle", "us06", "--mode", "cs"])
    assert rc == 3
    assert "Maximum_Iterations_Exceeded" in capsys.readouterr().err


def test_cycles_listing(capsys):
    assert main(["cycles"]) == 0
    text = capsys.readouterr().out
    for name in ("udds", "hwfet", "us06"):
        assert name in text
    assert main(["cycles", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    us06 = next(r for r in rows if r["name"] == "us06")
    assert us06["steps"] == 600 and 115 < us06["peak_request_kW"] < 125  # DESIGN.md: US06 peaks near 120 kW


def test_solve_json_of_a_model_with_two_states(capsys, tmp_path):
    out = tmp_path / "thermal.csv"
    rc = main(["solve", "problems/ecocar_thermal.toml", "--cycle", "us06", "--mode", "cs", "--method", "collocation",
               "--json", "--out", str(out)])
    assert rc == 0
    data = json.loads(capsys.readouterr().out)
    assert data["states"] == ["zeta", "T_K"]
    assert set(data["final_state"]) == {"zeta", "T_K"} and set(data["lambda0"]) == {"zeta", "T_K"}
    # the one-state keys keep their meaning for the SOE
    assert data["lambda0_g"] == data["lambda0"]["zeta"]
    assert data["zeta_final"] == pytest.approx(0.35, abs=1e-7)
    assert data["lambda0"]["T_K"] < 0
    assert "lambda_T_K_g" in out.read_text().splitlines()[0]


def test_one_state_methods_are_refused_on_a_two_state_model(capsys):
    rc = main(["solve", "problems/ecocar_thermal.toml", "--cycle", "us06", "--mode", "cs", "--method", "aecms"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "one-state series hybrid only" in err and "\n" not in err
    rc = main(["solve", "problems/ecocar_thermal.toml", "--cycle", "us06", "--mode", "cs", "--method", "ecms"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "needs the equivalence co-state" in err and "\n" not in err


def test_a_flag_of_another_method_is_an_error(capsys):
    rc = main(["solve", "problems/ecocar_phev.toml", "--cycle", "us06", "--mode", "cs", "--method", "dp", "--s-dis", "3"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "--s-dis is an option of method ecms, not of 'dp'" in err


def test_pmp_and_ecms_options_from_the_command_line(capsys):
    rc = main(["solve", "problems/ecocar_phev.toml", "--cycle", "us06", "--mode", "cs", "--method", "ecms",
               "--s-dis", "2.6", "--s-chg", "2.7", "--no-penalty-on", "--json"])
    data = json.loads(capsys.readouterr().out)
    assert rc == 0 and data["options"]["s_dis"] == 2.6 and data["options"]["penalty_on"] is False
