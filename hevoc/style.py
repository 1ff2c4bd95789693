"""One look for every hevoc figure: a colour per method, a line style per quantity.

Colour says which method drew a line, line style which quantity it is: DP is black, collocation
blue, PMP vermillion, ECMS green, i-ECMS purple, A-ECMS orange in every figure (the Okabe-Ito
colours, told apart with any colour vision); the general model's methods carry the same names and
colours. The quantities that share a panel have their own styles, the same in every figure: the
storage power solid, the genset power dashed (in a lighter shade of the method's colour), the
power request dotted grey, the brake dash-dot; the SOE, the other states and the co-states, each
in a panel of its own, are solid lines, the state bounds dashed grey. Where several solutions are
overlaid, each later one is drawn thinner, so that lines which coincide (collocation, PMP and DP
on one SOE trajectory) all stay visible: a dash pattern would break that (matplotlib scales dashes
with the line width, so dashed lines of different widths do not line up).

Every plotting function of hevoc (:func:`hevoc.plotting.plot_solution`,
:func:`hevoc.ocp.plotting.plot_ocp_solution`, ``Comparison.plot``, ``OcpComparison.plot`` and the
co-state reports' ``plot``) draws through the helpers below. A figure's record (the solutions
drawn into it, for the title and the layered widths) is kept beside it, keyed weakly by the
figure.

>>> method_color("dp"), method_color("collocation")
('#000000', '#0072b2')
>>> linestyle("storage"), linestyle("genset"), linestyle("request")
('-', '--', ':')
"""

from __future__ import annotations

import weakref
import zlib

import numpy as np

__all__ = ["METHOD_COLORS", "LINESTYLES", "method_color", "linestyle", "control_quantity", "line_style", "legend",
           "mask_unresolved", "unresolved_label", "draw_bounds", "register", "restack", "layer_width",
           "set_heading", "update_title", "fit_constant", "heading_of"]

#: a colour per method (the same names on the one-state and the general model)
METHOD_COLORS = {
    "dp": "#000000",
    "collocation": "#0072b2",
    "pmp": "#d55e00",
    "ecms": "#009e73",
    "iecms": "#cc79a7",
    "aecms": "#e69f00",
    # the closed-loop strategies (hevoc.rules, hevoc.mpc, hevoc.sdp): two rules or two predictors in
    # one figure are shades of their method's colour
    "rule": "#7f7f7f",
    "mpc": "#56b4e9",
    "sdp": "#8c564b",
}
#: colours for any other method name (chosen by the name, so always the same one)
SPARE_COLORS = ("#56b4e9", "#8c564b", "#7f7f7f", "#bcbd22", "#17becf")
#: the problem's own quantities (the power request) and the bounds: not a method's
REQUEST_COLOR = "0.55"
BOUND_COLOR = "0.35"

#: a line style per quantity, the same in every figure (distinct among the quantities of a panel)
LINESTYLES = {
    "soe": "-",                  # the state of energy zeta (its own panel)
    "state": "-",                # any other state of a general model (a temperature, ...; its own panel)
    "costate": "-",              # a co-state lambda (its own panel)
    "storage": "-",              # storage (battery) power P_ress (the power panel)
    "genset": "--",              # genset (bus) power P_gen
    "request": ":",              # the power request P_req
    "brake": "-.",               # friction brake power (a general model's control)
    "control": (0, (3, 1, 1, 1, 1, 1)),  # any other continuous control
    "bound": "--",               # a state bound (grey)
}
#: quantities drawn in a lighter shade of the method's colour (they share the panel of the
#: method's main line, the storage power)
SHADED = {"genset": 0.5, "brake": 0.35, "control": 0.35}
#: control name -> quantity (the rest are "control")
CONTROL_QUANTITIES = {"P_ress_W": "storage", "P_batt_W": "storage", "P_gen_W": "genset", "P_brake_W": "brake"}
#: line width (points) of a solution drawn alone
WIDTH_SINGLE = 1.6
#: line widths (points) of overlaid solutions, the last drawn thinnest: each earlier one is wider
#: by enough to leave a visible edge around the next, so lines that coincide (collocation, PMP and
#: DP on one SOE trajectory) all stay visible; n solutions take the last n of them (more than
#: len(WIDTHS): all of them, then WIDTH_MIN)
WIDTHS = (3.6, 2.5, 1.5, 0.9)
WIDTH_MIN = 0.8
#: width of step lines (powers: they change every step, a thick line hides them)
WIDTH_STEP_LINE = 0.8


def method_color(method: str | None, variant: int = 0) -> str:
    """The colour of ``method`` (a spare colour, fixed by the name, for another name).

    ``variant`` > 0 gives a shade of it (lighter, darker, lighter, ...; greys for DP's black):
    another solution of the same method in the same axes (a parameter study) keeps the method's
    colour family.

    >>> len({method_color("dp", v) for v in range(4)}), len({method_color("pmp", v) for v in range(5)})
    (4, 5)
    """
    base = METHOD_COLORS.get(str(method).lower()) if method is not None else None
    if base is None:
        base = SPARE_COLORS[zlib.crc32(str(method).encode()) % len(SPARE_COLORS)]
    if variant <= 0:
        return base
    if base == "#000000":  # black only gets lighter: greys
        return _lighten(base, min(0.8, 0.25 * variant))
    amount = min(0.8, 0.3 * ((variant + 1) // 2))
    if variant % 2 == 1:
        return _lighten(base, amount)
    rgb = np.array([int(base[i:i + 2], 16) / 255 for i in (1, 3, 5)]) * (1 - amount)
    return "#" + "".join(f"{int(round(255 * v)):02x}" for v in rgb)


def linestyle(quantity: str):
    """The line style of ``quantity`` (a key of :data:`LINESTYLES`)."""
    return LINESTYLES[quantity]


def control_quantity(name: str) -> str:
    """The quantity a general model's control is drawn as (storage power, brake, ...)."""
    return CONTROL_QUANTITIES.get(name, "control")


def _lighten(color: str, amount: float) -> str:
    rgb = np.array([int(color[i:i + 2], 16) / 255 for i in (1, 3, 5)])
    rgb = rgb + (1 - rgb) * amount
    return "#" + "".join(f"{int(round(255 * v)):02x}" for v in rgb)


def layer_width(layer: int, n_layers: int) -> float:
    """The width of the ``layer``-th of ``n_layers`` overlaid lines (0 is drawn first, widest).

    >>> layer_width(0, 1), [layer_width(i, 3) for i in range(3)], [layer_width(i, 6) for i in range(6)]
    (1.6, [2.5, 1.5, 0.9], [3.6, 2.5, 1.5, 0.9, 0.8, 0.8])
    """
    if n_layers <= 1:
        return WIDTH_SINGLE
    i = layer + max(0, len(WIDTHS) - n_layers)
    return WIDTHS[i] if i < len(WIDTHS) else WIDTH_MIN


def line_style(quantity: str, method: str | None = None, variant: int = 0, layer: int = 0, n_layers: int = 1,
               step: bool = False) -> dict:
    """Matplotlib keywords of one line: the method's colour (a lighter shade for a secondary
    quantity of the power panel), the quantity's style, the width of the ``layer``-th of
    ``n_layers`` overlaid solutions (:func:`layer_width`; ``step``: the thin width of a step line)."""
    width = WIDTH_STEP_LINE if step else layer_width(layer, n_layers)
    if quantity == "request":
        color = REQUEST_COLOR
    else:
        color = method_color(method, variant)
        if quantity in SHADED:
            color = _lighten(color, SHADED[quantity])
    return {"color": color, "linestyle": linestyle(quantity), "linewidth": width}


def legend(ax, **kwargs):
    """Place ``ax``'s legend where it covers no data: outside the axes, on the right, when the
    figure has a layout engine that makes room for it (every figure hevoc creates is constrained);
    otherwise (the user's own figure without a layout engine) at the best place inside, with a
    translucent frame."""
    handles, labels = ax.get_legend_handles_labels()
    if not handles:
        return None
    # the bounds after the solutions
    order = sorted(range(len(handles)), key=lambda i: handles[i].get_gid() == "bound")
    handles, labels = [handles[i] for i in order], [labels[i] for i in order]
    kw = {"fontsize": "small"}
    if ax.figure.get_layout_engine() is not None:
        kw.update(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, frameon=False)
    else:
        kw.update(loc="best", framealpha=0.8)
    kw.update(kwargs)
    return ax.legend(handles, labels, **kw)


def mask_unresolved(values, resolved):
    """``values`` with NaN where ``resolved`` is False (not drawn), and the number masked.

    >>> mask_unresolved([1.0, 2.0, 3.0], [True, True, False])
    (array([ 1.,  2., nan]), 1)
    """
    values = np.asarray(values, dtype=float)
    if resolved is None:
        return values.copy(), 0
    ok = np.asarray(resolved, dtype=bool)
    return np.where(ok, values, np.nan), int((~ok).sum())


def unresolved_label(label: str, n_unresolved: int) -> str:
    """The legend label of a co-state line with ``n_unresolved`` nodes left out."""
    if n_unresolved <= 0:
        return label
    return f"{label} ({n_unresolved} unresolved node{'s' if n_unresolved != 1 else ''} not drawn)"


def draw_bounds(ax, lo, hi, name: str, unit: str = "", data=None) -> None:
    """The bounds ``lo``, ``hi`` of a state as dashed grey lines, labelled once in the legend
    ("SOE bounds 0.32 / 0.38"). With ``data``, a bound far outside the data's range (more than
    20 % of it) is not drawn, and its value is given in the label instead ("off the axes")."""
    shown, off = [], []
    for b in (lo, hi):
        if b is None or not np.isfinite(b):
            continue
        if data is not None:
            d = np.asarray(data, dtype=float)
            d = d[np.isfinite(d)]
            if d.size:
                pad = 0.2 * float(np.ptp(d)) + 1e-12
                if not (d.min() - pad <= b <= d.max() + pad):
                    off.append(b)
                    continue
        shown.append(b)
    if not shown and not off:
        return
    u = f" {unit}" if unit and unit != "-" else ""
    label = name + (" " + " / ".join(f"{b:.6g}" for b in shown) + u if shown else "")
    if off:
        label += " (" + " / ".join(f"{b:.6g}" for b in off) + f"{u} off the axes)"
    if not shown:
        # the label alone, on an invisible line, so the legend still gives the bound
        ax.plot([], [], color=BOUND_COLOR, linestyle=linestyle("bound"), linewidth=0.9, label=label, gid="bound")
        return
    for i, b in enumerate(shown):
        ax.axhline(b, color=BOUND_COLOR, linestyle=linestyle("bound"), linewidth=0.9,
                   label=label if i == 0 else "_nolegend_", gid="bound")


def fit_constant(ax) -> None:
    """Autoscale ``ax``'s y axis to its lines; a (nearly) constant set of values gets a band of
    5 % of its size around it, so a constant co-state shows as a line, not as round-off."""
    ys = [np.asarray(line.get_ydata(), dtype=float) for line in ax.get_lines()
          if line.get_label() and not line.get_label().startswith("_") and np.size(line.get_ydata()) > 2]
    ys = [y[np.isfinite(y)] for y in ys]
    ys = [y for y in ys if y.size]
    ax.ticklabel_format(axis="y", useOffset=False)
    if not ys:
        return
    lo = min(float(y.min()) for y in ys)
    hi = max(float(y.max()) for y in ys)
    if hi - lo < 1e-3 * max(1.0, abs(hi)):
        pad = 0.05 * max(1.0, abs(hi))
        ax.set_ylim(lo - pad, hi + pad)
    else:
        ax.autoscale(enable=True, axis="y")
        ax.relim()
        ax.autoscale_view(scalex=False)


# ---- the title of a figure: every solution shown in it -------------------------------------

#: figure -> {"heading": str, "user": str | None, "entries": [entry]}; an entry is a dict of the
#: solution's label, method, fuel_g, extra text and (weak references to) its layered lines
_FIGURES: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _record(fig) -> dict:
    rec = _FIGURES.get(fig)
    if rec is None:
        rec = {"heading": None, "user": None, "entries": []}
        _FIGURES[fig] = rec
    return rec


def register(fig, label: str, method: str | None, fuel_g: float, extra: str = "") -> tuple[int, int]:
    """Record a solution drawn into ``fig``; returns ``(variant, layer)``: how many solutions of
    the same method with another label, and how many solutions in all, were drawn before it."""
    entries = _record(fig)["entries"]
    variant = len({e["label"] for e in entries if e["method"] == method and e["label"] != label})
    layer = len(entries)
    entries.append({"label": label, "method": method, "fuel_g": fuel_g, "extra": extra, "lines": []})
    return variant, layer


def restack(fig, lines=(), width_given: bool = False) -> None:
    """Add ``lines`` (the smooth lines of the solution registered last) to ``fig``'s record and
    set the width of every recorded line from its solution's place among all drawn
    (:func:`layer_width`): drawing a second solution widens the first. With ``width_given`` (the
    caller chose a width) the new lines keep theirs."""
    entries = _record(fig)["entries"]
    if entries and not width_given:
        entries[-1]["lines"].extend(weakref.ref(line) for line in lines)
    n = len(entries)
    for i, e in enumerate(entries):
        for ref in e["lines"]:
            line = ref()
            if line is not None:
                line.set_linewidth(layer_width(i, n))


def set_heading(fig, heading: str | None = None, user: str | None = None) -> None:
    """The first line of ``fig``'s title (the problem), unless one is set; ``user``: a title
    given by the caller, used as it is from now on."""
    rec = _record(fig)
    if heading and rec["heading"] is None:
        rec["heading"] = heading
    if user:
        rec["user"] = user


def update_title(fig, width: int = 110) -> None:
    """Set ``fig``'s title: the heading, then every solution drawn in it with its label and fuel
    (one solution: its extra figures too), wrapped to ``width`` characters."""
    rec = _record(fig)
    if rec["user"]:
        fig.suptitle(rec["user"])
        return
    entries = rec["entries"]
    if len(entries) == 1:
        e = entries[0]
        chunks = [f"{e['label']}: fuel {e['fuel_g']:.2f} g" + (f", {e['extra']}" if e["extra"] else "")]
    else:
        chunks = [f"{e['label']} ({e['fuel_g']:.2f} g)" for e in entries]
        if chunks:
            chunks[0] = "fuel: " + chunks[0]
    lines = [rec["heading"]] if rec["heading"] else []
    line = ""
    for chunk in chunks:  # wrapped between solutions, never inside one
        if line and len(line) + 2 + len(chunk) > width:
            lines.append(line + ",")
            line = chunk
        else:
            line = f"{line}, {chunk}" if line else chunk
    if line:
        lines.append(line)
    fig.suptitle("\n".join(lines))


def heading_of(scalars: dict) -> str:
    """A figure's heading from a Solution's scalars: the problem, with its cycle and mode unless
    its name holds them already (``ecocar_phev:udds:cs``)."""
    name = str(scalars.get("problem") or "")
    parts = [name] if name else []
    named = name.split(":")
    for key in ("cycle", "mode"):
        v = scalars.get(key)
        if v and str(v) not in named:
            parts.append(f"{key} {v}")
    return ", ".join(parts)
