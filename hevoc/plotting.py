"""Figures of solutions: SOE, power split and co-state against time, overlaid by method.

Colours and line styles come from :mod:`hevoc.style` (a colour per method, a line style per
quantity), the same in every figure.
"""

from __future__ import annotations

import numpy as np

from . import style

__all__ = ["plot_solution"]


def _width_given(line_kwargs) -> bool:
    return "linewidth" in line_kwargs or "lw" in line_kwargs

#: the powers drawn by default: all three for the first solution in the axes, then the storage only
POWERS = ("request", "genset", "storage")
_POWER_COLUMNS = {"request": "P_req_W", "genset": "P_gen_W", "storage": "P_ress_W"}


def plot_solution(solution, axes=None, label: str | None = None, title: str | None = None, powers=None,
                  **line_kwargs):
    """Draw the SOE, the power split and the co-state of ``solution``.

    Every call sets the axis labels (with units), the grid and the legends, whether the axes are
    new or given; the SOE bounds are drawn (and labelled) once per axes; co-state nodes the
    method could not resolve (``lambda_resolved`` False: DP's end spike) are not drawn, and the
    legend says how many; the figure's title names every solution drawn into it, with its fuel.

    Parameters
    ----------
    solution : hevoc.Solution
    axes : sequence of 3 Axes, optional
        Existing axes to draw into (overlay several solutions); a new figure if omitted.
    label : str, optional
        Legend label; the method name by default.
    title : str, optional
        The figure's title, used as it is (by default the problem, cycle and mode, then each
        solution drawn with its fuel).
    powers : sequence of str, optional
        Which of ``"request", "genset", "storage"`` to draw: all three for the first solution
        in the axes, the storage power only for the later ones, by default.
    **line_kwargs
        Passed to every line of this solution (e.g. ``color``), over the style's.

    Returns
    -------
    matplotlib.figure.Figure
    """
    if axes is None:
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(3, 1, sharex=True, figsize=(10.5, 7.5), layout="constrained")
    else:
        fig = axes[0].figure
    ax_soe, ax_pow, ax_lam = axes
    tab = solution.table
    s = solution.scalars
    method = s.get("method")
    label = label or method or "solution"
    extra = (f"cost {s.get('cost_g', np.nan):.2f} g, lambda0 {s.get('lambda0_g', np.nan):.1f} g"
             if "cost_g" in s else "")
    variant, layer = style.register(fig, label, method, s.get("fuel_g", np.nan), extra)
    first = layer == 0

    smooth = []  # the lines drawn in layers (style.restack sets their widths)

    def kw(quantity, step=False):
        return {**style.line_style(quantity, method, variant, layer, layer + 1, step=step), **line_kwargs}

    t = tab["t_s"].to_numpy()
    smooth += ax_soe.plot(t, tab["zeta"], label=label, **kw("soe"))
    if first:
        style.draw_bounds(ax_soe, s.get("zeta_min"), s.get("zeta_max"), "SOE bounds")
    steps = t[:-1]
    if powers is None:
        powers = POWERS if first else ("storage",)
    for q in powers:
        vals = tab[_POWER_COLUMNS[q]].to_numpy()[:-1] / 1e3
        lab = "request" if q == "request" else f"{q} ({label})"
        if q == "request" and any(line.get_label() == "request" for line in ax_pow.get_lines()):
            continue
        ax_pow.step(steps, vals, where="post", label=lab, **kw(q, step=True))
    if first:
        ax_pow.axhline(0, color="k", linewidth=0.5, label="_nolegend_")
    resolved = tab["lambda_resolved"] if "lambda_resolved" in tab else None
    lam, n_bad = style.mask_unresolved(tab["lambda_g"], resolved)
    if np.any(np.isfinite(lam)):
        smooth += ax_lam.plot(t, lam, label=style.unresolved_label(label, n_bad), **kw("costate"))
    style.restack(fig, smooth, width_given=_width_given(line_kwargs))
    style.fit_constant(ax_lam)
    ax_soe.set_ylabel("SOE zeta (-)")
    ax_pow.set_ylabel("electric power (kW)")
    ax_lam.set_ylabel("co-state lambda (g per unit SOE)")
    ax_lam.set_xlabel("time (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        style.legend(ax)
    style.set_heading(fig, style.heading_of(s), user=title)
    style.update_title(fig)
    return fig
