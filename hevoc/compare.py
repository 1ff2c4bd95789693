"""Every method on one problem: the seed's Tables 4.8/4.9, overlaid figures, the co-state report.

:func:`compare` runs the methods, normalises the figure of merit to DP (SOE-corrected fuel
(4.62)-(4.64) for charge-sustaining and free-SOE problems, the plug-in cost for "cd"),
and keeps every Solution so the figures overlay them. ECMS gets its equivalence factors
from a sweep (:func:`hevoc.ecms.ecms_sweep`, timed separately) unless they are given.
"""

from __future__ import annotations

import dataclasses
import pathlib
import re
import time
from typing import TYPE_CHECKING

import numpy as np

from . import _atomic
from ._checks import check_choice
from .progress import progress
from .solution import Solution

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["compare", "Comparison", "DEFAULT_METHODS", "write_comparison", "method_entries"]

DEFAULT_METHODS = ("dp", "collocation", "pmp", "ecms", "iecms", "aecms")
#: default ECMS sweep grids (the offline tuning of ECMS, seed 4.9.5): around the charge-sustaining
#: factor m1 Q_lhv / eps_bar ~ 2.8 for "cs"/"free"; lower for "cd", where electricity is cheaper
SWEEP_GRIDS = {"cs": np.round(np.arange(2.2, 3.41, 0.1), 3), "cd": np.round(np.arange(0.6, 3.01, 0.2), 3)}


def sweep_grid_for(problem) -> np.ndarray:
    """The default ECMS sweep grid of ``problem``: :data:`SWEEP_GRIDS` for "cs" and "cd"; for
    "free" (and custom costs), 13 factors from 0.7 to 1.3 times the powertrain's own
    ``s0 = m1' Q_lhv / eps_bar`` (``m1'``: the genset's fuel per electric joule), the factor that
    prices stored energy as the SOE correction does (EcoCAR 2.81, refuse truck 2.29)."""
    if problem.mode in SWEEP_GRIDS:
        return SWEEP_GRIDS[problem.mode]
    s0 = problem.model.genset.marginal_gpJ * problem.model.fuel_lhv_Jpkg / 1e3 / problem.soe_correction_eps
    return np.round(s0 * np.linspace(0.7, 1.3, 13), 3)


def write_comparison(folder, table, markdown: str, plot, costate, dpi: int = 110, manifest: dict | None = None,
                     extra=None) -> dict:
    """Write a comparison into ``folder``: ``comparison.csv`` (``table``), ``comparison.md``
    (``markdown``), ``comparison.png`` (the figure ``plot()`` draws) and, with a co-state report,
    its tables, Markdown and ``costate.png``; then ``manifest.json`` (the hevoc version, the time,
    ``manifest``'s entries and every file with its size and SHA-256).

    The files are built in a fresh temporary folder beside ``folder``, which is swapped in whole
    at the end (:func:`hevoc._atomic.replace_folder`): no file of an earlier run is left beside the
    new ones, and an interrupted run leaves the previous folder as it was. An existing ``folder``
    holding files hevoc did not write is refused (:class:`~hevoc.errors.ParameterError`).

    Parameters
    ----------
    extra : callable, optional
        ``extra(stage) -> dict`` writes more files into the folder being built and returns their
        paths by kind (e.g. :meth:`Comparison.save`'s solution tables).

    Returns
    -------
    dict
        The paths (in ``folder``) by kind.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = pathlib.Path(folder)
    with _atomic.replace_folder(folder, manifest) as stage:
        paths = {"table": stage / "comparison.csv", "markdown": stage / "comparison.md",
                 "figure": stage / "comparison.png"}
        with _atomic.write_file(paths["table"], "w", newline="") as fh:
            table.to_csv(fh, index=False, float_format="%.6f")
        _atomic.write_text(paths["markdown"], markdown)
        _save_figure(plot(), paths["figure"], dpi, plt)
        if costate is not None:
            paths.update(costate.save(stage))
            _save_figure(costate.plot(), stage / "costate.png", dpi, plt)
            paths["costate_figure"] = stage / "costate.png"
        if extra is not None:
            paths.update(extra(stage))
    return _atomic.relocate(paths, stage, folder)


def _save_figure(fig, path, dpi, plt) -> None:
    try:
        with _atomic.write_file(path, "wb") as fh:
            fig.savefig(fh, dpi=dpi, format=pathlib.Path(path).suffix.lstrip(".") or "png")
    finally:
        plt.close(fig)


@dataclasses.dataclass
class Comparison:
    problem: str
    table: pd.DataFrame
    solutions: dict
    costate: object | None
    sweep: pd.DataFrame | None
    sweep_s: float
    wall_s: float

    def to_markdown(self) -> str:
        key = self.table.attrs.get("figure", "fuel_corrected_g")
        lines = [f"# {self.problem}", "",
                 f"| method | {key} | relative to DP | delta SOE | lambda0 (g) | wall (s) |",
                 "|---|---|---|---|---|---|"]
        for _, r in self.table.iterrows():
            flag = "" if r["soe_bound_violation"] <= 1e-6 else f" (leaves the SOE bounds by {r['soe_bound_violation']:.3g})"
            if not r.get("success", True):
                flag += " (NOT A VALID SOLUTION)"
            lines.append(f"| {r['method']}{flag} | {r[key]:.2f} | {r['relative_to_dp']:.4f} | {r['delta_zeta']:+.4f} | "
                         f"{r['lambda0_g']:.1f} | {r['wall_s']:.3f} |")
        lines.append("")
        invalid = self.table[~self.table["success"].astype(bool)] if "success" in self.table else self.table.iloc[:0]
        for _, r in invalid.iterrows():
            lines.append(f"NOT A VALID SOLUTION: {r['method']}: {r['status']}.")
        unmet = float(self.table["unmet_energy_J"].max()) if "unmet_energy_J" in self.table else 0.0
        if unmet > 0:
            sol = next(iter(self.solutions.values()))
            steps = sol.scalars.get("capped_steps", 0)
            lines.append(f"UNMET request: {unmet / 3.6e6:.4f} kWh at {steps} capped step(s) "
                         "(cap_power: every method serves the same capped request; P_unmet_W in the tables).")
        if len(invalid) or unmet > 0:
            lines.append("")
        lines.append(f"Total wall time {self.wall_s:.2f} s (ECMS sweep excluded: {self.sweep_s:.2f} s).")
        return "\n".join(lines) + "\n"

    def plot(self):
        """SOE, storage power and co-state of every method, overlaid: a colour per method
        (:mod:`hevoc.style`), the SOE bounds, DP's unresolved co-state left out, every method
        and its fuel in the title."""
        import matplotlib.pyplot as plt

        from . import style
        from .plotting import plot_solution

        fig, axes = plt.subplots(3, 1, sharex=True, figsize=(11, 8), layout="constrained")
        first = next(iter(self.solutions.values()), None)
        heading = style.heading_of(first.scalars) if first is not None else self.problem
        style.set_heading(fig, f"{heading}: every method (cf. seed Figs 4.53-4.58)")
        for name, sol in self.solutions.items():
            plot_solution(sol, axes=axes, label=name, powers=("storage",))
        axes[1].set_ylabel("storage power (kW)")
        return fig

    def __repr__(self) -> str:
        from ._display import comparison_repr

        return comparison_repr(self)

    def _repr_html_(self) -> str:
        from ._display import comparison_html

        return comparison_html(self)

    def save(self, folder, manifest: dict | None = None) -> dict:
        """Write the comparison into ``folder`` (:func:`write_comparison`), with the ECMS sweep
        (``ecms_sweep.csv``) and every method's table (``solution_<method>.csv``), swapped in
        whole; returns the paths by kind."""
        def extra(stage):
            paths = {}
            if self.sweep is not None:
                with _atomic.write_file(stage / "ecms_sweep.csv", "w", newline="") as fh:
                    self.sweep.to_csv(fh, index=False, float_format="%.6f")
                paths["sweep"] = stage / "ecms_sweep.csv"
            for name, sol in self.solutions.items():
                sol.to_csv(stage / f"solution_{name}.csv")
            return paths

        return write_comparison(folder, self.table, self.to_markdown(), self.plot, self.costate, dpi=110,
                                manifest=manifest, extra=extra)


_LABEL = re.compile(r"[A-Za-z0-9_.-]+")


def method_entries(methods, known) -> dict:
    """``{label: (method, options or None)}`` of ``compare``'s ``methods`` (DP first, as "dp"):
    a name is its own label with compare's default options (``None``); ``(label, method,
    options)`` names its row. A label given twice, or one that is not a plain file-name word (it
    names ``solution_<label>.csv``), is refused."""
    from .errors import ParameterError

    if isinstance(methods, str):
        raise ParameterError(f"methods must be a sequence of method names, got the string {methods!r} "
                             "(a list: ['dp', 'collocation'])")
    out = {"dp": ("dp", None)}
    for entry in methods:
        if isinstance(entry, str):
            name = check_choice(entry, list(known), "method")
            label, given = name, None
        elif isinstance(entry, (tuple, list)) and len(entry) == 3:
            label, name, given = entry
            name = check_choice(name, list(known), "method")
            if not isinstance(label, str) or not _LABEL.fullmatch(label):
                raise ParameterError(f"the label {label!r} of method '{name}' must be a word of letters, digits "
                                     "and _.- (it names the row and the file solution_<label>.csv)")
            if given is None:
                given = {}
            if not isinstance(given, dict) and not hasattr(given, "kwargs"):
                raise ParameterError(f"the options of '{label}' must be a dict of keywords or an options object "
                                     f"(hevoc.options), got {type(given).__name__}")
        else:
            raise ParameterError(f"a method entry is a name or (label, method, options), got {entry!r}")
        if label in out and not (label == "dp" and given is None):
            raise ParameterError(f"the method label {label!r} is given twice; give each entry its own label")
        out[label] = (name, given)
    return out


def compare(problem, methods=DEFAULT_METHODS, *, ecms_factors=None, costate=True, sweep_grid=None,
            options: dict | None = None) -> Comparison:
    """Run ``methods`` on ``problem`` and tabulate them against DP.

    Parameters
    ----------
    methods : sequence of str or (label, method, options)
        Any of ``dp, collocation, pmp, ecms, iecms, aecms`` and the closed-loop ``rule, mpc, sdp``
        (DP is always run: it is the reference); an entry ``(label, method, options)`` runs
        ``method`` with ``options`` (a dict of its keywords or its options object,
        :mod:`hevoc.options`) under the row name ``label`` (letters, digits, ``_.-``), so one
        method can appear with several settings, e.g.
        ``("mpc_constant_60s", "mpc", {"horizon_s": 60, "predictor": "constant"})``.
    ecms_factors : (float, float), optional
        ``(s_dis, s_chg)`` for ECMS; by default the best pair of a sweep over ``sweep_grid``
        (both factors; default :func:`sweep_grid_for`).
    costate : bool
        Build the co-state report (needs collocation, PMP and DP).
    options : dict, optional
        ``{method: {option: value}}`` passed to each method's solve (e.g. ``{"dp": {"grid":
        {"zeta": 51, "T_K": 97}}}``); given options take precedence over the ones the comparison
        chooses (the ECMS factors of its sweep, i-ECMS's PMP lambda0).

    On a general :class:`hevoc.ocp.OCP` this is :func:`hevoc.ocp.compare.compare_ocp` (methods
    ``dp``, ``collocation``, ``pmp``, or the problem's own ``compare_methods``: the P2's add ECMS
    and i-ECMS; every state's final value and co-state in the table).
    """
    import pandas as pd

    from .ocp import OCP

    if isinstance(problem, OCP):
        from .ocp.compare import compare_ocp, default_methods

        if ecms_factors is not None or sweep_grid is not None:
            from .errors import ParameterError

            raise ParameterError("ecms_factors and sweep_grid belong to the one-state ECMS; a general model has none")
        chosen = default_methods(problem) if tuple(methods) == DEFAULT_METHODS else methods
        return compare_ocp(problem, chosen, costate=costate, options=options)
    from .costate import costate_report
    from .ecms import ecms_sweep
    from .solve import METHODS, solve

    runs = method_entries(methods, METHODS)
    options = dict(options or {})
    for m in options:  # the options of the entries compare runs with its own choices (named ones carry theirs)
        check_choice(m, [label for label, (_m, given) in runs.items() if given is None], "method of the options")
    t_all = time.perf_counter()
    sols: dict[str, Solution] = {}
    walls = {}
    sweep_table, sweep_s = None, 0.0
    bar = progress(len(runs), f"compare {problem.name}", unit="method")
    for label, (m, given) in runs.items():
        bar.set_postfix_str(label)
        if given is not None:
            t = time.perf_counter()
            sols[label] = solve(problem, method=m, options=given) if not isinstance(given, dict) else \
                solve(problem, method=m, **given)
            walls[label] = time.perf_counter() - t
            bar.update()
            continue
        opts = {}
        if m == "ecms":
            if ecms_factors is None and not {"s_dis", "s_chg"} <= set(options.get("ecms", {})):
                t = time.perf_counter()
                grid = sweep_grid_for(problem) if sweep_grid is None else sweep_grid
                sweep_table, best = ecms_sweep(problem, grid, grid)
                sweep_s = time.perf_counter() - t
                ecms_factors = (best["s_dis"], best["s_chg"])
            if ecms_factors is not None:
                opts = {"s_dis": float(ecms_factors[0]), "s_chg": float(ecms_factors[1])}
        if m == "iecms" and "pmp" in sols:
            opts = {"lambda0_g": sols["pmp"].lambda0_g}
        opts.update(options.get(m, {}))
        t = time.perf_counter()
        sols[m] = solve(problem, method=m, **opts)
        walls[m] = time.perf_counter() - t
        bar.update()
    bar.close()
    report = None
    if costate and {"dp", "collocation", "pmp"} <= set(sols):
        report = costate_report(problem, sols["collocation"], sols["pmp"], sols["dp"])
    wall = time.perf_counter() - t_all - sweep_s
    key = "cost_g" if problem.mode == "cd" or problem.formulation.mode == "custom" else "fuel_corrected_g"
    ref = sols["dp"].scalars[key]
    rows = []
    for m, sol in sols.items():
        s = sol.scalars
        rows.append({"method": m, "fuel_g": s["fuel_g"], "fuel_corrected_g": s["fuel_corrected_g"], "cost_g": s["cost_g"],
                     "relative_to_dp": s[key] / ref, "delta_zeta": s["delta_zeta"], "lambda0_g": s["lambda0_g"],
                     "soe_bound_violation": s["soe_bound_violation"], "unmet_energy_J": s["unmet_energy_J"],
                     "wall_s": walls[m], "status": s["status"], "success": s["success"]})
    table = pd.DataFrame(rows)
    table.attrs["figure"] = key
    return Comparison(problem=problem.name, table=table, solutions=sols, costate=report, sweep=sweep_table,
                      sweep_s=sweep_s, wall_s=wall)
