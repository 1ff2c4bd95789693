"""Every method on one general OCP: the table normalised to DP, overlaid figures, the co-state report.

The figure of merit is the SOE-corrected fuel where the problem prices the SOE change (modes
``cs`` and ``free``), the total cost otherwise (plug-in ``cd``, custom costs).
"""

from __future__ import annotations

import dataclasses
import time
from typing import TYPE_CHECKING

from .._checks import check_choice
from ..progress import progress

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["compare_ocp", "OcpComparison", "OCP_DEFAULT_METHODS", "default_methods"]

OCP_DEFAULT_METHODS = ("dp", "collocation", "pmp")


def default_methods(problem) -> tuple:
    """The methods a comparison of ``problem`` runs by default: its ``compare_methods`` where it
    declares them (the P2: DP, PMP, ECMS, i-ECMS and the relaxed collocation), else
    :data:`OCP_DEFAULT_METHODS`."""
    return tuple(getattr(problem, "compare_methods", OCP_DEFAULT_METHODS))


@dataclasses.dataclass
class OcpComparison:
    """The comparison of methods on one OCP (``table``, one row per method), their Solutions and
    the co-state report."""

    problem: str
    table: pd.DataFrame
    solutions: dict
    costate: object | None
    wall_s: float
    states: tuple

    def to_markdown(self) -> str:
        key = self.table.attrs.get("figure", "cost_g")
        heads = [f"final {s}" for s in self.states] + [f"lambda0 {s}" for s in self.states]
        lines = [f"# {self.problem}", "", f"| method | {key} | relative to DP | " + " | ".join(heads)
                 + " | status |", "|---|---|---|" + "---|" * (len(heads) + 1)]
        for _, r in self.table.iterrows():
            vals = [f"{r[f'final_{s}']:.5g}" for s in self.states] + [f"{r[f'lambda0_{s}']:.5g}" for s in self.states]
            lines.append(f"| {r['method']} | {r[key]:.3f} | {r['relative_to_dp']:.5f} | " + " | ".join(vals)
                         + f" | {r['status']} |")
        if "unmet_energy_J" in self.table and self.table["unmet_energy_J"].max() > 0:
            lines += ["", f"UNMET request: {self.table['unmet_energy_J'].max() / 3.6e6:.4f} kWh (cap_power: every method "
                      "serves the same capped request; P_unmet_W in the tables)."]
        for m, sol in self.solutions.items():
            if "lower_bound_g" in sol.scalars:
                s = sol.scalars
                lines += ["", f"{m}: relaxation lower bound {s['lower_bound_g']:.3f} g, the rounded solution "
                          f"{s['cost_g']:.3f} g, gap {100 * s['gap']:.3f} % ({s['bound_text']})"]
            if "published_lower_bound_g" in sol.scalars:
                s = sol.scalars
                lines += ["", f"{m}: dual bound of the problem as stated {s['published_lower_bound_g']:.3f} g, its "
                          "integer solutions "
                          + ", ".join(f"{k} {v:.3f} g" for k, v in s["published_bound_checks"].items())
                          + f", gap of the best {100 * s['published_gap']:.3f} % ({s['published_bound_text']})"]
        return "\n".join(lines) + "\n"

    def plot(self):
        """Every method's states, controls and co-states, overlaid: a colour per method
        (:mod:`hevoc.style`), every method and its fuel in the title."""
        import matplotlib.pyplot as plt

        from .. import style

        n_ax = 2 * len(self.states) + 1
        fig, axes = plt.subplots(n_ax, 1, sharex=True, figsize=(11, 2.2 * n_ax), layout="constrained")
        first = next(iter(self.solutions.values()))
        style.set_heading(fig, f"{style.heading_of(first.scalars) or self.problem}: every method")
        for name, sol in self.solutions.items():
            sol.plot(axes=axes, label=name)
        return fig

    def __repr__(self) -> str:
        from .._display import comparison_repr

        return comparison_repr(self)

    def _repr_html_(self) -> str:
        from .._display import comparison_html

        return comparison_html(self)

    def save(self, folder) -> dict:
        """Write ``comparison.csv`` (without the wall times), ``comparison.md``, ``comparison.png``
        and the co-state report (:func:`hevoc.compare.write_comparison`)."""
        from ..compare import write_comparison

        return write_comparison(folder, self.table.drop(columns=["wall_s"]), self.to_markdown(), self.plot,
                                self.costate, dpi=100)


def compare_ocp(problem, methods=None, *, options: dict | None = None,
                costate: bool = True) -> OcpComparison:
    """Run ``methods`` (DP always: the reference) on the OCP ``problem`` and tabulate them.

    Parameters
    ----------
    methods : sequence of str, optional
        Methods of :data:`hevoc.solve.OCP_METHODS` (default: the problem's own ``compare_methods``
        where it declares them, else :data:`OCP_DEFAULT_METHODS`).
    options : dict, optional
        ``{method: {option: value}}`` passed to each method, over the problem's own
        ``method_defaults`` (a problem file's settings); i-ECMS takes PMP's ``lambda0`` when PMP
        runs before it and no ``costate_g`` is given.
    costate : bool
        Build the co-state report of every state (needs collocation).
    """
    import pandas as pd

    from .costate import ocp_costate_report
    from ..solve import OCP_METHODS, solve

    options = dict(options or {})
    if methods is None:
        methods = default_methods(problem)
    methods = list(dict.fromkeys(["dp"] + [check_choice(m, list(OCP_METHODS), "method") for m in methods]))
    for m in options:
        check_choice(m, methods, "method of the options")
    t_all = time.perf_counter()
    sols, walls = {}, {}
    bar = progress(len(methods), f"compare {problem.name}", unit="method")
    for m in methods:
        bar.set_postfix_str(m)
        # over the problem's own settings of the method, which hevoc.solve takes (a problem file's, e.g. the P2's)
        opts = dict(options.get(m, {}))
        if m == "iecms" and "pmp" in sols and "costate_g" not in opts:
            opts["costate_g"] = dict(sols["pmp"].lambda0)  # PMP's lambda0 on this cycle, as computed above
        t = time.perf_counter()
        sols[m] = solve(problem, method=m, **opts)
        walls[m] = time.perf_counter() - t
        bar.update()
    bar.close()
    report = None
    if costate and "collocation" in sols:
        # on the problem the collocation solved (the P2's smooth twin: its multipliers are of that NLP);
        # with discrete controls, the NLP on PMP's schedule where the collocation solved it (the
        # relaxation's rounded schedule is another one: its multipliers price other arcs)
        twin = getattr(problem, "collocation_problem", None)
        col = sols["collocation"]
        held = col.related.get("pmp_schedule") if "pmp" in sols else None
        reference = ("the NLP on PMP's discrete schedule (split and SOC by Ipopt on the smooth twin), "
                     "not the rounded relaxation's" if held is not None else "")
        report = ocp_costate_report(twin() if callable(twin) else problem, held if held is not None else col,
                                    sols.get("pmp"), sols.get("dp"), reference=reference)
    key = "fuel_corrected_g" if problem.mode in ("cs", "free") and problem.soe_correction_gpu is not None else "cost_g"
    ref = sols["dp"].scalars[key]
    rows = []
    names = problem.state_names
    for m, sol in sols.items():
        s = sol.scalars
        row = {"method": m, "fuel_g": s["fuel_g"], "fuel_corrected_g": s.get("fuel_corrected_g", float("nan")),
               "cost_g": s["cost_g"], "relative_to_dp": s[key] / ref}
        row.update({f"final_{k}": s["final_state"][k] for k in names})
        row.update({f"lambda0_{k}": s["lambda0"][k] for k in names})
        if "unmet_energy_J" in s:
            row["unmet_energy_J"] = s["unmet_energy_J"]
        # a relaxation's bound and its gap (collocation of a model with discrete controls), else NaN
        row.update({"lower_bound_g": s.get("lower_bound_g", float("nan")), "gap": s.get("gap", float("nan"))})
        row.update({"bound_violation": max(s["bound_violation"].values()), "success": s["success"],
                    "status": s["status"], "wall_s": walls[m]})
        rows.append(row)
    table = pd.DataFrame(rows)
    table.attrs["figure"] = key
    return OcpComparison(problem=problem.name, table=table, solutions=sols, costate=report,
                         wall_s=time.perf_counter() - t_all, states=tuple(names))
