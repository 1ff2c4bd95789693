"""Short reprs and small HTML tables (Jupyter's ``_repr_html_``) of the result objects: a
:class:`~hevoc.solution.Solution`, a comparison (one-state or general model) and a co-state report.

A repr is one line (the problem, the method or methods, the fuel or figure of merit, the status);
the tables behind it stay in their attributes (``.table``, ``.checks``).
"""

from __future__ import annotations

import html
import math

import numpy as np

#: a status longer than this is cut (with "...") in a repr; the whole one is ``sol.status``
STATUS_CHARS = 60


def _num(v, fmt: str) -> str:
    try:
        v = float(v)
    except (TypeError, ValueError):
        return str(v)
    return "nan" if math.isnan(v) else format(v, fmt)


def _cut(text, n: int = STATUS_CHARS) -> str:
    text = str(text)
    return text if len(text) <= n else text[:n - 3] + "..."


def _where(scalars: dict, fallback: str = "") -> str:
    from .style import heading_of

    return heading_of(scalars) or fallback


def _table(header, rows) -> str:
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


# ---- Solution -------------------------------------------------------------------------------

def solution_repr(sol) -> str:
    """``Solution(method=..., problem=..., cycle=..., mode=..., fuel_g=..., cost_g=..., <final
    state>, lambda0_g=..., status=...)`` on one line."""
    s = sol.scalars
    states = s.get("states")
    if states and len(states) > 1:
        final = "final_state={" + ", ".join(f"{k}: {_num(v, '.5g')}" for k, v in s.get("final_state", {}).items()) + "}"
    else:
        final = f"zeta_final={_num(s.get('zeta_final', np.nan), '.5f')}"
    parts = [f"method={s.get('method')!r}", f"problem={s.get('problem')!r}"]
    if s.get("cycle"):
        parts.append(f"cycle={s.get('cycle')!r}")
    parts += [f"mode={s.get('mode')!r}", f"fuel_g={_num(s.get('fuel_g', np.nan), '.3f')}",
              f"cost_g={_num(s.get('cost_g', np.nan), '.3f')}", final]
    if "lambda0_g" in s:
        parts.append(f"lambda0_g={_num(s['lambda0_g'], '.2f')}")
    parts.append(f"status={_cut(s.get('status'))!r}")
    return "Solution(" + ", ".join(parts) + ")"


def solution_html(sol) -> str:
    """A two-column table of the Solution's main figures."""
    s = sol.scalars
    rows = [("method", s.get("method")), ("problem", _where(s, str(s.get("problem"))))]
    rows += [(k, _num(s[k], ".3f")) for k in ("fuel_g", "fuel_corrected_g", "cost_g") if k in s]
    if s.get("states") and len(s["states"]) > 1:
        rows += [(f"final {k}", _num(v, ".5g")) for k, v in s.get("final_state", {}).items()]
        rows += [(f"lambda0 {k}", _num(v, ".5g")) for k, v in s.get("lambda0", {}).items()]
    else:
        rows += [(k, _num(s[k], ".5f")) for k in ("zeta_initial", "zeta_final") if k in s]
        if "lambda0_g" in s:
            rows.append(("lambda0_g", _num(s["lambda0_g"], ".3f")))
    rows += [("status", s.get("status")), ("success", s.get("success")),
             ("wall_s", _num(s.get("wall_s", np.nan), ".3f")), ("steps", s.get("n_steps"))]
    return f"<p><b>Solution</b> ({len(sol.table)} nodes in <code>.table</code>)</p>" + _table(("figure", "value"), rows)


# ---- comparisons ----------------------------------------------------------------------------

def _key(table) -> str:
    return table.attrs.get("figure", "fuel_corrected_g")


def _succeeded(comparison) -> int:
    return sum(bool(getattr(sol, "success", False)) for sol in comparison.solutions.values())


def _checks(report) -> str:
    if report is None:
        return ""
    return "pass" if report.passed else "FAIL"


def comparison_repr(comparison) -> str:
    """``Comparison(<problem, cycle, mode>; <figure>: dp 250.12, ...; 6/6 succeeded; co-state checks
    pass)`` on one line (the table is ``.table``)."""
    first = next(iter(comparison.solutions.values()), None)
    where = _where(first.scalars, comparison.problem) if first is not None else comparison.problem
    key = _key(comparison.table)
    vals = ", ".join(f"{r['method']} {_num(r[key], '.2f')}" for _, r in comparison.table.iterrows())
    checks = _checks(comparison.costate)
    return (f"{type(comparison).__name__}({where}; {key}: {vals}; {_succeeded(comparison)}/"
            f"{len(comparison.solutions)} succeeded" + (f"; co-state checks {checks}" if checks else "") + ")")


def comparison_html(comparison) -> str:
    """A table of the methods: fuel, the figure of merit, relative to DP, status."""
    first = next(iter(comparison.solutions.values()), None)
    where = _where(first.scalars, comparison.problem) if first is not None else comparison.problem
    key = _key(comparison.table)
    cols = ["method", "fuel_g"] + ([key] if key != "fuel_g" else []) + ["relative_to_dp", "status"]
    rows = []
    for _, r in comparison.table.iterrows():
        rows.append([r["method"]] + [_num(r[c], ".2f") for c in cols[1:-2]]
                    + [_num(r["relative_to_dp"], ".5f"), _cut(r["status"])])
    checks = _checks(comparison.costate)
    note = f"; co-state checks {checks}" if checks else ""
    return (f"<p><b>{html.escape(type(comparison).__name__)}</b>, {html.escape(where)}: "
            f"{_succeeded(comparison)}/{len(comparison.solutions)} succeeded{note}</p>" + _table(cols, rows))


# ---- co-state reports -----------------------------------------------------------------------

def report_repr(report) -> str:
    """``CostateReport(<problem>: 6 of 8 checks applicable, all pass)`` (or the failing ones)."""
    app = report.checks[report.checks["applicable"]]
    failed = list(app.loc[~app["passed"], "check"])
    states = getattr(report, "states", ())
    where = report.problem + (f", states {', '.join(states)}" if states else "")
    verdict = "all pass" if not failed else f"{len(failed)} FAIL: " + _cut("; ".join(failed), 120)
    return f"{type(report).__name__}({where}: {len(app)} of {len(report.checks)} checks applicable, {verdict})"


def report_html(report) -> str:
    """A table of the checks: result, measured error, tolerance."""
    rows = []
    for _, r in report.checks.iterrows():
        res = "n/a" if not r["applicable"] else ("pass" if r["passed"] else "FAIL")
        err = "" if not np.isfinite(r["error"]) else f"{r['error']:.3g}"
        rows.append([r["check"], res, err, f"{r['tolerance']:.3g}"])
    return (f"<p><b>{html.escape(type(report).__name__)}</b>, {html.escape(report.problem)} "
            f"({len(report.table)} nodes in <code>.table</code>)</p>"
            + _table(("check", "result", "measured error", "tolerance"), rows))
