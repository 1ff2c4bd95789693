"""Figures of general-model solutions: every state, the controls and every co-state against time."""

from __future__ import annotations

import numpy as np

from .solution import costate_column

__all__ = ["plot_ocp_solution"]


def plot_ocp_solution(solution, axes=None, label: str | None = None, title: str | None = None, **line_kwargs):
    """Draw each state (with its bounds), the continuous controls and each co-state.

    Parameters
    ----------
    solution : hevoc.Solution
        A Solution of a general-model method (it has ``scalars["states"]``).
    axes : sequence of ``2 * n_states + 1`` Axes, optional
        Axes to draw into (overlay several solutions); a new figure otherwise.
    label : str, optional
        Legend label (the method by default).
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    s = solution.scalars
    states = s["states"]
    n_ax = 2 * len(states) + 1
    if axes is None:
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(n_ax, 1, sharex=True, figsize=(9, 2.2 * n_ax), constrained_layout=True)
        new = True
    else:
        if len(axes) != n_ax:
            raise ValueError(f"give {n_ax} axes (each state, the controls, each co-state), got {len(axes)}")
        fig = axes[0].figure
        new = False
    tab = solution.table
    label = label or s.get("method", "solution")
    t = tab["t_s"].to_numpy()
    units = s.get("state_units", {})
    cost_unit = s.get("cost_unit", "g")
    for ax, name in zip(axes[:len(states)], states):
        ax.plot(t, tab[name], label=label, **line_kwargs)
        ax.set_ylabel(f"{name} ({units.get(name, '-')})")
        if new:
            lo, hi = s.get("state_bounds", {}).get(name, (np.nan, np.nan))
            for b, txt in ((lo, "lower bound"), (hi, "upper bound")):
                if np.isfinite(b) and (np.nanmin(tab[name]) - 0.2 * np.ptp(tab[name]) <= b
                                       <= np.nanmax(tab[name]) + 0.2 * np.ptp(tab[name]) + 1e-12):
                    ax.axhline(b, color="k", linestyle="--", linewidth=0.7, label=txt)
    ax_u = axes[len(states)]
    for name, unit in s.get("control_units", {}).items():
        vals = tab[name].to_numpy()[:-1]
        scale, u = (1e3, "kW") if unit == "W" else (1.0, unit)
        ax_u.step(t[:-1], vals / scale, where="post", linewidth=0.8, label=f"{name} [{u}] ({label})")
    ax_u.set_ylabel("controls")
    resolved = tab["lambda_resolved"].to_numpy().astype(bool) if "lambda_resolved" in tab else np.ones(t.size, bool)
    for ax, name in zip(axes[len(states) + 1:], states):
        col = costate_column(name, cost_unit)
        lam = np.where(resolved, tab[col].to_numpy(), np.nan)
        lab = label if resolved.all() else f"{label} (unresolved nodes not drawn)"
        ax.plot(t, lam, label=lab, **line_kwargs)
        ax.set_ylabel(f"{col} ({cost_unit}/{units.get(name, '-')})")
        ax.ticklabel_format(axis="y", useOffset=False)
    axes[-1].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    if new:
        fig.suptitle(title or f"{s.get('problem', '')} ({s.get('method')}): fuel {s.get('fuel_g', np.nan):.2f} g, "
                     f"cost {s.get('cost_g', np.nan):.2f} {cost_unit}")
    return fig
