"""Figures of general-model solutions: every state, the controls and every co-state against time.

Colours and line styles come from :mod:`hevoc.style`, as for the one-state figures.
"""

from __future__ import annotations

import numpy as np

from .. import style
from ..plotting import _width_given
from .solution import costate_column

__all__ = ["plot_ocp_solution"]


def plot_ocp_solution(solution, axes=None, label: str | None = None, title: str | None = None, **line_kwargs):
    """Draw each state (with its bounds), the continuous controls and each co-state.

    Every call sets the axis labels (with units), the grid and the legends, whether the axes are
    new or given; each state's bounds are drawn and labelled once per axes (a bound far from the
    trajectory is given in the legend only); co-state nodes the method could not resolve are not
    drawn, and the legend says how many; the title names every solution drawn, with its fuel.

    Parameters
    ----------
    solution : hevoc.Solution
        A Solution of a general-model method (it has ``scalars["states"]``).
    axes : sequence of ``2 * n_states + 1`` Axes, optional
        Axes to draw into (overlay several solutions); a new figure otherwise.
    label : str, optional
        Legend label (the method by default).
    title : str, optional
        The figure's title, used as it is (by default the problem, cycle and mode, then each
        solution drawn with its fuel).
    **line_kwargs
        Passed to every line of this solution, over the style's.

    Returns
    -------
    matplotlib.figure.Figure
    """
    s = solution.scalars
    states = s["states"]
    n_ax = 2 * len(states) + 1
    if axes is None:
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(n_ax, 1, sharex=True, figsize=(10.5, 2.2 * n_ax), layout="constrained")
    else:
        if len(axes) != n_ax:
            raise ValueError(f"give {n_ax} axes (each state, the controls, each co-state), got {len(axes)}")
        fig = axes[0].figure
    tab = solution.table
    method = s.get("method")
    label = label or method or "solution"
    cost_unit = s.get("cost_unit", "g")
    extra = f"cost {s.get('cost_g', np.nan):.2f} {cost_unit}" if "cost_g" in s else ""
    variant, layer = style.register(fig, label, method, s.get("fuel_g", np.nan), extra)
    first = layer == 0

    smooth = []  # the lines drawn in layers (style.restack sets their widths)

    def kw(quantity, step=False):
        return {**style.line_style(quantity, method, variant, layer, layer + 1, step=step), **line_kwargs}

    t = tab["t_s"].to_numpy()
    units = s.get("state_units", {})
    for ax, name in zip(axes[:len(states)], states):
        smooth += ax.plot(t, tab[name], label=label, **kw("soe" if name == "zeta" else "state"))
        ax.set_ylabel(f"{name} ({units.get(name, '-')})")
        if first:
            lo, hi = s.get("state_bounds", {}).get(name, (np.nan, np.nan))
            style.draw_bounds(ax, lo, hi, "SOE bounds" if name == "zeta" else f"{name} bounds",
                              units.get(name, ""), data=tab[name].to_numpy())
    ax_u = axes[len(states)]
    for name, unit in s.get("control_units", {}).items():
        vals = tab[name].to_numpy()[:-1]
        scale, u = (1e3, "kW") if unit == "W" else (1.0, unit)
        ax_u.step(t[:-1], vals / scale, where="post", label=f"{name} [{u}] ({label})",
                  **kw(style.control_quantity(name), step=True))
    ax_u.set_ylabel("controls")
    resolved = tab["lambda_resolved"] if "lambda_resolved" in tab else None
    for ax, name in zip(axes[len(states) + 1:], states):
        col = costate_column(name, cost_unit)
        lam, n_bad = style.mask_unresolved(tab[col], resolved)
        smooth += ax.plot(t, lam, label=style.unresolved_label(label, n_bad), **kw("costate"))
        ax.set_ylabel(f"{col} ({cost_unit}/{units.get(name, '-')})")
        style.fit_constant(ax)
    style.restack(fig, smooth, width_given=_width_given(line_kwargs))
    axes[-1].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        style.legend(ax)
    style.set_heading(fig, style.heading_of(s), user=title)
    style.update_title(fig)
    return fig
