"""Figures of solutions: SOE, power split and co-state against time, overlaid by method."""

from __future__ import annotations

import numpy as np

__all__ = ["plot_solution"]


def plot_solution(solution, axes=None, label: str | None = None, title: str | None = None, **line_kwargs):
    """Draw the SOE, the power split and the co-state of ``solution``.

    Parameters
    ----------
    solution : hevoc.Solution
    axes : sequence of 3 Axes, optional
        Existing axes to draw into (overlay several solutions); a new figure if omitted.
    label : str, optional
        Legend label; the method name by default.
    title : str, optional
        Figure title; problem, mode and fuel by default (new figures only).

    Returns
    -------
    matplotlib.figure.Figure
    """
    if axes is None:
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(3, 1, sharex=True, figsize=(9, 7.5), constrained_layout=True)
        new = True
    else:
        fig = axes[0].figure
        new = False
    ax_soe, ax_pow, ax_lam = axes
    tab = solution.table
    s = solution.scalars
    label = label or s.get("method", "solution")
    t = tab["t_s"].to_numpy()
    ax_soe.plot(t, tab["zeta"], label=label, **line_kwargs)
    steps = t[:-1]
    step_kw = dict(where="post", linewidth=0.8)
    if new:
        ax_pow.step(steps, tab["P_req_W"].to_numpy()[:-1] / 1e3, color="0.6", label="request", **step_kw)
        ax_pow.step(steps, tab["P_gen_W"].to_numpy()[:-1] / 1e3, color="C1", label="genset", **step_kw)
        ax_pow.step(steps, tab["P_ress_W"].to_numpy()[:-1] / 1e3, color="C0", label="storage", **step_kw)
    else:
        ax_pow.step(steps, tab["P_ress_W"].to_numpy()[:-1] / 1e3, label=f"storage ({label})", **step_kw)
    lam = tab["lambda_g"].to_numpy()
    if np.any(np.isfinite(lam)):
        ax_lam.plot(t, lam, label=label, **line_kwargs)
        ax_lam.ticklabel_format(axis="y", useOffset=False)
        lo, hi = np.nanmin(lam), np.nanmax(lam)
        if new and hi - lo < 1e-3 * max(1.0, abs(hi)):  # a constant co-state: show it as a line
            pad = 0.05 * max(1.0, abs(hi))
            ax_lam.set_ylim(lo - pad, hi + pad)
    if new:
        ax_soe.set_ylabel("SOE zeta (-)")
        ax_pow.set_ylabel("electric power (kW)")
        ax_lam.set_ylabel("co-state lambda (g)")
        ax_lam.set_xlabel("time (s)")
        for ax in axes:
            ax.grid(True, alpha=0.3)
        ax_pow.axhline(0, color="k", linewidth=0.5)
        for key in ("zeta_min", "zeta_max"):
            if key in s:
                ax_soe.axhline(s[key], color="k", linestyle="--", linewidth=0.7)
        fig.suptitle(
            title
            or f"{s.get('problem', '')}: fuel {s.get('fuel_g', float('nan')):.2f} g, "
            f"cost {s.get('cost_g', float('nan')):.2f} g, lambda0 {s.get('lambda0_g', float('nan')):.1f} g"
        )
    for ax in axes:
        ax.legend(loc="best", fontsize="small")
    return fig
