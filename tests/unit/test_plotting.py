"""Figures that explain themselves (issue 14, item 4) and the short reprs of the result objects.

Synthetic Solutions (a table and the scalars the figures read) keep these fast; one short real
solve checks the same on a method's own output.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402
from matplotlib.colors import to_hex  # noqa: E402

import hevoc  # noqa: E402
from hevoc import style  # noqa: E402
from hevoc.compare import Comparison  # noqa: E402
from hevoc.costate import CostateReport  # noqa: E402
from hevoc.ocp.compare import OcpComparison  # noqa: E402
from hevoc.ocp.costate import OcpCostateReport  # noqa: E402
from hevoc.solution import Solution  # noqa: E402

N = 40


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def one_state(method="collocation", fuel=100.0, lam=-2300.0, unresolved=()):
    t = np.arange(N + 1, dtype=float)
    resolved = np.ones(N + 1, dtype=bool)
    resolved[list(unresolved)] = False
    lam_g = np.full(N + 1, lam)
    lam_g[list(unresolved)] = 1e5  # a DP end spike: must not be drawn
    step = np.r_[np.linspace(-20e3, 20e3, N), np.nan]
    table = pd.DataFrame({"t_s": t, "zeta": 0.35 + 0.01 * np.sin(t / 7), "P_ress_W": step,
                          "P_gen_W": np.r_[np.full(N, 15e3), np.nan], "P_req_W": step + np.r_[np.full(N, 15e3), np.nan],
                          "P_brake_W": np.r_[np.zeros(N), np.nan], "lambda_g": lam_g, "lambda_resolved": resolved})
    scalars = {"method": method, "mode": "cs", "problem": "ecocar_phev:udds:cs", "cycle": "udds", "n_steps": N,
               "fuel_g": fuel, "fuel_corrected_g": fuel + 0.5, "cost_g": fuel, "zeta_min": 0.32, "zeta_max": 0.38,
               "zeta_initial": 0.35, "zeta_final": 0.35, "delta_zeta": 0.0, "lambda0_g": lam,
               "soe_bound_violation": 0.0, "status": "Solve_Succeeded", "success": True, "wall_s": 0.1}
    return Solution(table=table, scalars=scalars)


def two_state(method="collocation", fuel=300.0, unresolved=()):
    t = np.arange(N + 1, dtype=float)
    resolved = np.ones(N + 1, dtype=bool)
    resolved[list(unresolved)] = False
    table = pd.DataFrame({"t_s": t, "zeta": np.linspace(0.9, 0.4, N + 1), "T_K": np.linspace(298, 317, N + 1),
                          "P_ress_W": np.r_[np.full(N, 10e3), np.nan], "P_brake_W": np.r_[np.zeros(N), np.nan],
                          "lambda_g": np.full(N + 1, -822.0), "lambda_T_K_g": np.linspace(-8, 0, N + 1),
                          "lambda_resolved": resolved})
    scalars = {"method": method, "mode": "cd", "problem": "ecocar_thermal:us06:cd", "cycle": "us06", "n_steps": N,
               "states": ["zeta", "T_K"], "fuel_g": fuel, "cost_g": fuel + 400, "cost_unit": "g",
               "state_units": {"zeta": "-", "T_K": "K"}, "control_units": {"P_ress_W": "W", "P_brake_W": "W"},
               "state_bounds": {"zeta": [0.3, 0.9], "T_K": [200.0, 333.15]},
               "final_state": {"zeta": 0.4, "T_K": 317.0}, "lambda0": {"zeta": -822.0, "T_K": -8.0},
               "status": "Solve_Succeeded", "success": True, "wall_s": 0.1}
    return Solution(table=table, scalars=scalars)


def line_of(ax, label):
    found = [ln for ln in ax.get_lines() if ln.get_label() == label or ln.get_label().startswith(label + " (")]
    assert found, (label, [ln.get_label() for ln in ax.get_lines()])
    return found[0]


# ---- labels, units, legends in the user's own axes ------------------------------------------

def test_plot_into_given_axes_keeps_labels_units_and_legends():
    fig, axes = plt.subplots(3, 1, sharex=True)
    one_state().plot(axes=axes)
    labels = [ax.get_ylabel() for ax in axes]
    assert labels == ["SOE zeta (-)", "electric power (kW)", "co-state lambda (g per unit SOE)"]
    assert axes[-1].get_xlabel() == "time (s)"
    assert all(ax.get_legend() is not None for ax in axes)
    # the SOE bounds are drawn and named in the legend
    soe_legend = [t.get_text() for t in axes[0].get_legend().get_texts()]
    assert "SOE bounds 0.32 / 0.38" in soe_legend


def test_ocp_plot_into_given_axes_keeps_labels_and_units():
    fig, axes = plt.subplots(5, 1, sharex=True)
    two_state().plot(axes=axes)
    labels = [ax.get_ylabel() for ax in axes]
    assert labels[:2] == ["zeta (-)", "T_K (K)"] and "(g/K)" in labels[4]
    assert all(ax.get_legend() is not None for ax in axes)
    texts = [t.get_text() for t in axes[1].get_legend().get_texts()]
    # the bounds (200 K, 333.15 K) are far from the trajectory: named in the legend, not drawn
    assert "T_K bounds (200 / 333.15 K off the axes)" in texts, texts
    assert not any(ln.get_gid() == "bound" and len(ln.get_ydata()) for ln in axes[1].get_lines())


def test_legend_outside_the_axes_in_a_constrained_figure():
    fig = one_state().plot()
    assert fig.get_layout_engine() is not None
    fig.canvas.draw()
    for ax in fig.axes:  # every legend right of its axes: it covers no data
        assert ax.get_legend().get_window_extent().x0 >= ax.get_window_extent().x1 - 1


# ---- one colour per method, one line style per quantity -------------------------------------

def test_methods_get_their_colour_in_every_figure():
    fig1 = one_state("dp").plot()
    one_state("collocation").plot(axes=fig1.axes)
    fig2 = one_state("collocation").plot()
    c_dp = to_hex(line_of(fig1.axes[0], "dp").get_color())
    c_col1 = to_hex(line_of(fig1.axes[0], "collocation").get_color())
    c_col2 = to_hex(line_of(fig2.axes[0], "collocation").get_color())
    assert c_dp != c_col1
    assert c_col1 == c_col2 == style.method_color("collocation")
    # the same colour in the comparison and in the co-state report
    comp = comparison()
    c_cmp = to_hex(line_of(comp.plot().axes[0], "collocation").get_color())
    assert c_cmp == c_col1
    rep = report()
    assert to_hex(line_of(rep.plot().axes[0], "collocation").get_color()) == c_col1
    assert to_hex(line_of(rep.plot().axes[0], "dp").get_color()) == c_dp


def test_line_style_per_quantity_and_shades_for_one_method():
    fig = one_state().plot()
    ax_pow = fig.axes[1]
    styles = {q: line_of(ax_pow, q).get_linestyle() for q in ("request", "genset", "storage")}
    assert len(set(styles.values())) == 3
    assert styles["storage"] == "-" and styles["genset"] == "--" and styles["request"] == ":"
    # a second solution of the same method keeps its colour family, in another shade
    one_state(fuel=101.0).plot(axes=fig.axes, label="heavier")
    assert to_hex(line_of(fig.axes[0], "heavier").get_color()) != style.method_color("collocation")
    assert style.method_color("pmp") != style.method_color("ecms") != style.method_color("iecms")
    assert style.method_color("some_new_method") == style.method_color("some_new_method")


def test_overlaid_lines_are_layered_widest_first():
    fig = one_state("dp").plot()
    assert line_of(fig.axes[0], "dp").get_linewidth() == style.WIDTH_SINGLE
    one_state("collocation").plot(axes=fig.axes)
    assert line_of(fig.axes[0], "dp").get_linewidth() > line_of(fig.axes[0], "collocation").get_linewidth()
    for n in range(2, 9):  # never wider than the one drawn before
        widths = [style.layer_width(i, n) for i in range(n)]
        assert widths == sorted(widths, reverse=True) and widths[0] > widths[1], (n, widths)
    fig = comparison().plot()
    widths = [line_of(fig.axes[0], m).get_linewidth() for m in ("dp", "collocation", "pmp")]
    assert widths[0] > widths[1] > widths[2]


# ---- unresolved co-state ---------------------------------------------------------------------

def test_unresolved_costate_nodes_are_not_drawn_and_the_legend_says_so():
    bad = range(N - 4, N + 1)
    fig = one_state("dp", unresolved=bad).plot()
    line = line_of(fig.axes[2], "dp")
    y = np.asarray(line.get_ydata(), dtype=float)
    assert np.isnan(y[list(bad)]).all() and np.isfinite(y[:N - 4]).all()
    assert "5 unresolved nodes not drawn" in line.get_label()
    assert fig.axes[2].get_ylim()[1] < 0  # the 1e5 spike does not set the scale
    # the comparison, the co-state report and the general model's figure as well
    comp = comparison(dp_unresolved=bad)
    y = np.asarray(line_of(comp.plot().axes[2], "dp").get_ydata(), dtype=float)
    assert np.isnan(y[list(bad)]).all()
    rep = report(dp_unresolved=bad)
    y = np.asarray(line_of(rep.plot().axes[0], "dp").get_ydata(), dtype=float)
    assert np.isnan(y[list(bad)]).all()
    fig = two_state("dp", unresolved=bad).plot()
    y = np.asarray(line_of(fig.axes[4], "dp").get_ydata(), dtype=float)
    assert np.isnan(y[list(bad)]).all() and "unresolved" in line_of(fig.axes[4], "dp").get_label()


# ---- titles ----------------------------------------------------------------------------------

def test_overlay_title_names_every_solution_with_its_fuel():
    axes = one_state("collocation", fuel=845.41).plot().axes
    one_state("dp", fuel=846.02).plot(axes=axes, label="dp 601")
    title = axes[0].figure._suptitle.get_text()
    assert "ecocar_phev:udds:cs" in title
    assert "fuel: collocation (845.41 g), dp 601 (846.02 g)" in title
    fig = comparison().plot()
    title = fig._suptitle.get_text()
    assert all(m in title for m in ("dp", "collocation", "pmp"))
    fig = ocp_comparison().plot()
    assert all(m in fig._suptitle.get_text() for m in ("dp", "collocation", "pmp"))


def test_a_long_title_wraps_between_solutions():
    fig = None
    for i in range(8):
        sol = one_state(fuel=1000.0 + i)
        fig = sol.plot(axes=None if fig is None else fig.axes, label=f"a long label number {i}")
    lines = fig._suptitle.get_text().split("\n")
    assert len(lines) >= 3 and all(len(line) <= 111 for line in lines)
    for i in range(8):
        assert any(f"a long label number {i} ({1000 + i:.2f} g)" in line for line in lines)


def test_a_given_title_is_kept():
    fig = one_state().plot(title="my study")
    one_state("dp").plot(axes=fig.axes)
    assert fig._suptitle.get_text() == "my study"


# ---- reprs -----------------------------------------------------------------------------------

def comparison(dp_unresolved=()):
    sols = {"dp": one_state("dp", 101.0, unresolved=dp_unresolved), "collocation": one_state("collocation", 100.0),
            "pmp": one_state("pmp", 100.0)}
    table = pd.DataFrame([{"method": m, "fuel_g": s.fuel_g, "fuel_corrected_g": s.fuel_corrected_g,
                           "cost_g": s.cost_g, "relative_to_dp": s.fuel_corrected_g / 101.5, "delta_zeta": 0.0,
                           "lambda0_g": s.lambda0_g, "soe_bound_violation": 0.0, "wall_s": 0.1,
                           "status": s.status} for m, s in sols.items()])
    table.attrs["figure"] = "fuel_corrected_g"
    return Comparison(problem="ecocar_phev:udds:cs", table=table, solutions=sols, costate=report(),
                      sweep=pd.DataFrame({"s_dis": np.arange(200.0)}), sweep_s=1.0, wall_s=2.0)


def ocp_comparison():
    sols = {m: two_state(m) for m in ("dp", "collocation", "pmp")}
    table = pd.DataFrame([{"method": m, "fuel_g": 300.0, "cost_g": 700.0, "relative_to_dp": 1.0,
                           "success": True, "status": "Solve_Succeeded", "wall_s": 0.1} for m in sols])
    table.attrs["figure"] = "cost_g"
    return OcpComparison(problem="ecocar_thermal:us06:cd", table=table, solutions=sols, costate=None, wall_s=1.0,
                         states=("zeta", "T_K"))


def report(dp_unresolved=()):
    t = np.arange(N + 1, dtype=float)
    resolved = np.ones(N + 1, dtype=bool)
    resolved[list(dp_unresolved)] = False
    table = pd.DataFrame({"t_s": t, "zeta": np.full(N + 1, 0.35), "lambda_collocation_g": np.full(N + 1, -2300.0),
                          "lambda_pmp_g": np.full(N + 1, -2300.0),
                          "lambda_dp_g": np.where(resolved, -2301.0, 1e5), "dp_resolved": resolved})
    checks = pd.DataFrame([{"check": "lambda constant", "applicable": True, "passed": True, "error": 1e-9,
                            "tolerance": 1e-6, "detail": ""},
                           {"check": "lambda(tf) = dphi/dzeta", "applicable": False, "passed": False,
                            "error": np.nan, "tolerance": 1e-3, "detail": ""}])
    return CostateReport(table=table, checks=checks, problem="ecocar_phev:udds:cs")


def test_reprs_are_short_lines():
    for obj in (one_state(), two_state(), comparison(), ocp_comparison(), report()):
        text = repr(obj)
        assert len(text) < 300 and "\n" not in text, text
        assert "DataFrame" not in text and "t_s" not in text, text
    assert repr(comparison()).startswith("Comparison(ecocar_phev:udds:cs; fuel_corrected_g: dp 101.50, ")
    assert "3/3 succeeded" in repr(comparison()) and "co-state checks pass" in repr(comparison())
    assert str(comparison()) == repr(comparison())  # print(comparison) shows the line
    text = repr(one_state())
    assert "method='collocation'" in text and "fuel_g=100.000" in text and "status='Solve_Succeeded'" in text
    assert "final_state={zeta: 0.4, T_K: 317}" in repr(two_state())
    assert repr(report()) == "CostateReport(ecocar_phev:udds:cs: 1 of 2 checks applicable, all pass)"
    ocp_rep = OcpCostateReport(table=report().table, checks=report().checks, problem="p", states=("zeta", "T_K"))
    assert repr(ocp_rep).startswith("OcpCostateReport(p, states zeta, T_K: ")


def test_long_status_is_cut_in_the_repr():
    sol = one_state()
    sol.scalars["status"] = "Solve_Succeeded; " + "leaves the bounds of T_K; " * 20
    assert len(repr(sol)) < 300 and "..." in repr(sol)


def test_repr_html_tables():
    for obj in (one_state(), two_state(), comparison(), ocp_comparison(), report()):
        text = obj._repr_html_()
        assert "<table" in text and "</table>" in text
        assert len(text) < 5000
    assert "<td>collocation</td>" in comparison()._repr_html_()
    assert "lambda0 T_K" in two_state()._repr_html_()


# ---- a real solve ----------------------------------------------------------------------------

def test_real_dp_and_collocation_overlay():
    cycle = hevoc.cycles.load("udds").head(80)
    problem = hevoc.load_problem("ecocar_phev", cycle=cycle, mode="cs")
    col = hevoc.solve(problem)
    dp = hevoc.solve(problem, method="dp", grid_soe=101, grid_control=41)
    axes = col.plot().axes
    dp.plot(axes=axes)
    assert [ax.get_ylabel() for ax in axes][0] == "SOE zeta (-)"
    y = np.asarray(line_of(axes[2], "dp").get_ydata(), dtype=float)
    resolved = dp.table["lambda_resolved"].to_numpy()
    assert np.isnan(y[~resolved]).all() and np.isfinite(y[resolved]).all()
    title = axes[0].figure._suptitle.get_text()
    assert f"collocation ({col.fuel_g:.2f} g), dp ({dp.fuel_g:.2f} g)" in title
    assert len(repr(col)) < 300 and "<table" in col._repr_html_()
