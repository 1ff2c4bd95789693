"""The ``hevoc`` command line.

``hevoc solve PROBLEM.toml --cycle NAME_OR_CSV [--cycle ...] --mode cs|cd|free [--method collocation|dp|pmp|ecms|iecms|aecms]
[--transcription trapezoidal|radau] [--degree D] [--grid-soe N] [--grid-control N] [--json]
[--out FILE.csv] [--plot FILE.png] [--quiet]``
solves one problem; ``hevoc compare PROBLEM.toml --cycle ... --mode cs|cd|free [--methods ...] [--json]
[--out DIR]`` runs every method and normalises to DP; ``hevoc sweep PROBLEM --set NAME=START:STOP:COUNT
[--set ...] [--cycle ...] [--mode ...] [--method ...] --out STORE.parquet [--scheduler ADDRESS | --workers N]
[--trajectories]`` runs a design study (:mod:`hevoc.study`); ``hevoc cycles`` lists the built-in cycles.

A user mistake (bad file, unknown name, infeasible problem, an output path that cannot be
written) exits with status 2 and a one-line message on stderr, before any solving; a solver that
does not converge (or a general model's invalid solution) exits with status 3; Ctrl-C exits with
status 130 and one line; a closed standard output (``hevoc ... --json | head``) exits with
status 141 and no message. Output files are written atomically (:mod:`hevoc._atomic`): ``--out`` and
``--plot`` through a temporary file beside them, renamed when complete; ``compare --out DIR``
through a fresh temporary folder swapped in whole, with a ``manifest.json``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import pathlib
import signal
import sys
import time

from . import _atomic, _json
from . import cycles as _cycles
from .config import build_model, load_problem, problem_path, read_problem_file
from .errors import HevocError, OutputError, ParameterError, SolverError
from .options import OPTIONS, cli_fields, options_for
from .solve import METHODS, solve

__all__ = ["main"]

JSON_KEYS = (
    "method",
    "mode",
    "n_steps",
    "fuel_g",
    "fuel_corrected_g",
    "cost_g",
    "zeta_initial",
    "zeta_final",
    "lambda0_g",
    "lambda_final_g",
    "status",
    "iterations",
    "wall_s",
)


def cm_default_methods() -> str:
    """The default ``--methods`` of ``hevoc compare`` (every one-state method)."""
    return ",".join(("dp", "collocation", "pmp", "ecms", "iecms", "aecms"))


def _parser() -> argparse.ArgumentParser:
    from . import __version__

    ap = argparse.ArgumentParser(prog="hevoc", description="Optimal energy management of hybrid electric vehicles.")
    ap.add_argument("--version", action="version", version=f"hevoc {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)
    s = sub.add_parser("solve", help="solve one problem on one cycle (or a composite)")
    s.add_argument("problem", help="problem TOML file (e.g. problems/ecocar_phev.toml) or its name")
    s.add_argument("--cycle", action="append", required=True, metavar="NAME_OR_CSV",
                   help="built-in cycle name or CSV (time_s,speed_mps[,grade_rad]); repeat for a composite")
    s.add_argument("--mode", required=True, help="cs (charge-sustaining), cd (plug-in) or free (SOE-corrected); "
                   "a problem file may declare others (p2_parallel: window)")
    s.add_argument("--method", default="collocation", help=f"one of {', '.join(METHODS)}")
    _option_flags(s)
    s.add_argument("--grid", action="append", default=[], metavar="STATE=N",
                   help="DP on a model with several states: grid points of STATE (repeat per state), e.g. "
                        "--grid zeta=301 --grid T_K=21")
    s.add_argument("--costate", action="append", default=[], metavar="STATE=G",
                   help="ECMS / i-ECMS on a model with several states: the equivalence co-state of STATE in g per "
                        "unit (repeat per state), e.g. --costate zeta=-2300")
    s.add_argument("--train-cycle", action="append", default=[], metavar="NAME_OR_CSV",
                   help="SDP: a training cycle (repeat; default: the built-in cycles other than the ones solved)")
    s.add_argument("--save-policy", metavar="FILE.npz", help="SDP: write the trained policy (and its Markov chain) here")
    s.add_argument("--cap-power", action="store_true", help="cap infeasible power requests, report unmet energy")
    _set_flag(s)
    s.add_argument("--json", action="store_true", help="print one JSON object of the results")
    s.add_argument("--out", metavar="FILE.csv", help="write the solution table as CSV")
    s.add_argument("--plot", metavar="FILE.png", help="write the SOE / power / co-state figure")
    s.add_argument("--quiet", action="store_true", help="print nothing but errors (and --json)")
    cm = sub.add_parser("compare", help="run every method on one problem; table normalised to DP")
    cm.add_argument("problem", help="problem TOML file (e.g. problems/ecocar_phev.toml) or its name")
    cm.add_argument("--cycle", action="append", required=True, metavar="NAME_OR_CSV",
                    help="built-in cycle name or CSV (time_s,speed_mps[,grade_rad]); repeat for a composite")
    cm.add_argument("--mode", required=True, help="cs, cd or free (or a mode the problem file declares)")
    cm.add_argument("--methods", default=cm_default_methods(),
                    help="comma-separated methods (DP always runs: it is the reference; on a model with several "
                         "states: dp, collocation, pmp)")
    cm.add_argument("--ecms-factors", metavar="S_DIS,S_CHG", help="skip the ECMS sweep and use these factors")
    cm.add_argument("--cap-power", action="store_true", help="cap infeasible power requests, report unmet energy")
    _set_flag(cm)
    cm.add_argument("--json", action="store_true", help="print one JSON object")
    cm.add_argument("--out", metavar="DIR", help="write tables, figures and the co-state report here")
    cm.add_argument("--quiet", action="store_true", help="print nothing but errors (and --json)")
    c = sub.add_parser("cycles", help="list the built-in cycles")
    c.add_argument("--problem", default="ecocar_phev", help="problem whose vehicle gives the peak power request")
    c.add_argument("--json", action="store_true", help="print a JSON list of the cycles")
    _sweep_parser(sub)
    pa = sub.add_parser("params", help="list every parameter of a problem file: value, unit, source")
    pa.add_argument("problem", help="problem TOML file or its name")
    _set_flag(pa)
    pa.add_argument("--json", action="store_true", help="print a JSON list of {key, value, unit, source}")
    return ap


def _set_flag(parser) -> None:
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", dest="set_params",
                        help="change a parameter of the file, by dotted name (repeatable): "
                             "--set battery.energy_J=30e6 --set genset.power_max_W=50e3; `hevoc params PROBLEM` "
                             "lists them")


def _sweep_parser(sub) -> None:
    sw = sub.add_parser("sweep", help="a design study: the factorial of parameter values, cycles, modes and methods, "
                        "one solve per case, into a Parquet store (resumes where it stopped)")
    sw.add_argument("problem", help="problem TOML file (e.g. problems/ecocar_phev.toml) or its name")
    sw.add_argument("--set", action="append", default=[], metavar="NAME=VALUES", dest="set_params",
                    help="a parameter's values: START:STOP:COUNT (COUNT evenly spaced, ends included), a comma list "
                         "a,b,c or one value; repeat for the factorial: --set battery.energy_J=10e6:40e6:7 "
                         "--set genset.power_max_W=80e3,95e3")
    sw.add_argument("--cycle", action="append", default=[], metavar="NAME_OR_CSV",
                    help="a cycle of the study (repeat: one case per cycle; a composite as udds+hwfet); default udds")
    sw.add_argument("--mode", action="append", default=[], help="a mode of the study (repeat); default cs")
    sw.add_argument("--method", action="append", default=[], help=f"a method of the study (repeat; one of "
                    f"{', '.join(METHODS)}); default collocation")
    sw.add_argument("--out", required=True, metavar="STORE.parquet",
                    help="the study's store: a folder of Parquet chunks (created; an existing store resumes)")
    where = sw.add_mutually_exclusive_group()
    where.add_argument("--scheduler", metavar="ADDRESS", help="run the cases on this Dask scheduler "
                       "(tcp://host:8786) instead of local processes")
    where.add_argument("--workers", type=int, metavar="N",
                       help="local worker processes (default: every usable core; 1 runs them in this process)")
    sw.add_argument("--retries", type=int, default=2, metavar="N", help="retries of a case whose worker died (default 2)")
    sw.add_argument("--chunk-size", type=int, default=None, metavar="N", help="finished cases per chunk file")
    sw.add_argument("--trajectories", action="store_true", help="also store each case's solution table")
    sw.add_argument("--sensitivity", action="append", default=[], metavar="NAME", dest="sensitivities",
                    help="a dotted parameter: the collocation cases' rows also hold the optimum's derivatives "
                         "with respect to it (repeatable)")
    sw.add_argument("--rerun-failed", action="store_true", help="run again the cases the store holds as failed")
    sw.add_argument("--cap-power", action="store_true", help="cap infeasible power requests, report unmet energy")
    _option_flags(sw)
    sw.add_argument("--json", action="store_true", help="print one JSON object: counts, failures, store")
    sw.add_argument("--quiet", action="store_true", help="print nothing but errors (and --json)")


def _sweep_cmd(args) -> int:
    from .study import run_sweep
    from .study.cases import parse_values
    from .study.sweep import CHUNK_SIZE

    params = {}
    for text in args.set_params:
        name, sep, raw = text.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ParameterError(f"--set {text!r}: write NAME=VALUES, e.g. --set battery.energy_J=10e6:40e6:7")
        if name in params:
            raise ParameterError(f"--set {name} given twice; give its values once (a comma list a,b,c)")
        params[name] = parse_values(raw, f"--set {text}")
    result = run_sweep(args.problem, params, args.cycle or None, args.mode or None, args.method or None,
                       options=_sweep_options(args), store=args.out, scheduler=args.scheduler, workers=args.workers, retries=args.retries,
                       trajectories=args.trajectories, cap_power=args.cap_power or None,
                       rerun_failed=args.rerun_failed, chunk_size=args.chunk_size or CHUNK_SIZE,
                       sensitivities=args.sensitivities or None)
    summary = result.summary()
    if args.json:
        print(_json.dumps(summary))
    elif not args.quiet:
        print(f"sweep {args.problem}: {result.cases} cases ({result.ran} solved now on {result.runner}, "
              f"{result.skipped} in the store already), {result.failed} failed, {len(result.lost)} lost; "
              f"{result.wall_s:.1f} s")
        print(f"  store           {args.out}  (hevoc.study.read_store)")
        for row in summary["failures"][:10]:
            print(f"  failed {row['key'][:12]}  {row['status']}: {_one_line(row['error'] or '')[:160]}")
        if len(summary["failures"]) > 10:
            print(f"  ... and {len(summary['failures']) - 10} more failed")
    if result.failed or result.lost:
        print(f"hevoc: solver failed: {result.failed} of {result.cases} cases failed, {len(result.lost)} lost"
              + (" (run again to resume them)" if result.lost else "") + f"; the table is in {args.out}",
              file=sys.stderr)
        return EXIT_SOLVER_FAILED
    return EXIT_OK


def _sweep_options(args) -> dict:
    """The method options given as flags, for each method of the study that takes them (a flag that
    none of them takes is an error naming the methods it belongs to)."""
    from .study.cases import StudySpec

    given = {k: getattr(args, k) for k in cli_fields() if getattr(args, k, None) is not None}
    if not given:
        return {}
    kind = StudySpec.of(args.problem).kind
    methods = args.method or ["collocation"]
    options = {m: {k: v for k, v in given.items() if k in OPTIONS[(kind, m)].names()}
               for m in methods if (kind, m) in OPTIONS}
    for k in given:
        if not any(k in opts for opts in options.values()):
            owners = sorted({m for (knd, m), c in OPTIONS.items() if knd == kind and k in c.names()})
            raise ParameterError(f"--{k.replace('_', '-')} is an option of method {' / '.join(owners) or 'none'}, "
                                 f"not of the study's {', '.join(methods)}")
    return {m: opts for m, opts in options.items() if opts}


def _params_of(args) -> dict:
    """The ``--set NAME=VALUE`` assignments as the ``params`` of :func:`load_problem` (a name given
    twice is refused: which one was meant?)."""
    from .params import parse_assignment

    params = {}
    for text in args.set_params:
        name, value = parse_assignment(text)
        if name in params:
            raise ParameterError(f"--set {name} given twice ({params[name]!r} and {value!r}); give it once")
        params[name] = value
    return params


def _params_cmd(args) -> int:
    from .params import parameters

    table = parameters(args.problem, _params_of(args))
    if args.json:
        print(_json.dumps(table.to_dict("records")))
        return 0
    width = max(len(k) for k in table["key"])
    for row in table.itertuples():
        value = f"{row.value:g}" if isinstance(row.value, float) else str(row.value)
        unit = row.unit or "-"
        print(f"{row.key:{width}s}  {value:>12s} {unit:8s} {row.source}")
    return 0


def _option_flags(parser) -> None:
    """One flag per command-line field of every method's options (:func:`hevoc.options.cli_fields`);
    a flag not given leaves the method's default."""
    for name, (typ, text, metavar) in cli_fields().items():
        flag = "--" + name.replace("_", "-")
        if typ is bool:
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=None, help=text)
        else:
            parser.add_argument(flag, type=typ, default=None, metavar=metavar or name.upper(), help=text)


#: the flags of a model with several states, and the methods that take them
_OCP_FLAGS = {"grid": ("dp",), "costate": ("ecms", "iecms")}


def _given(args, cls, kind: str) -> dict:
    """The options of ``cls`` given on the command line; a flag of another method's options (or of
    the other kind of problem) is an error naming where it belongs (nothing given is dropped)."""
    from .errors import ParameterError

    names = cls.names()
    for k in cli_fields():
        if getattr(args, k, None) is not None and k not in names:
            owners = sorted({m for (knd, m), c in OPTIONS.items() if knd == kind and k in c.names()})
            where = (f"of method {' / '.join(owners)}" if owners else
                     "of the one-state series hybrid" if kind == "ocp" else "of a model with several states")
            raise ParameterError(f"--{k.replace('_', '-')} is an option {where}, not of '{cls.method}' here")
    for k, methods in _OCP_FLAGS.items():
        if getattr(args, k, None) and (kind != "ocp" or cls.method not in methods):
            raise ParameterError(f"--{k} is an option of method {' / '.join(methods)} on a model with several states")
    return {k: getattr(args, k) for k in names if getattr(args, k, None) is not None}


def _method_options(args) -> dict:
    from ._checks import check_choice

    check_choice(args.method, list(METHODS), "method")
    opts = _given(args, options_for("series", args.method), "series")
    if args.method == "dp":
        opts["quiet"] = True if args.quiet else None  # bars go to stderr: --json's stdout stays clean
    for flag, value in (("--train-cycle", args.train_cycle), ("--save-policy", args.save_policy)):
        if value and args.method != "sdp":
            raise ParameterError(f"{flag} is an option of method sdp, not of '{args.method}'")
    if args.train_cycle:
        opts["train_cycles"] = tuple(args.train_cycle)
    return opts


#: exit statuses of the command line
EXIT_OK, EXIT_USER_ERROR, EXIT_SOLVER_FAILED, EXIT_INTERRUPTED, EXIT_BROKEN_PIPE = 0, 2, 3, 130, 141


def _input_files(args) -> list[pathlib.Path]:
    """The files a run reads: the problem TOML and the cycle CSVs given as paths."""
    files = [problem_path(args.problem)]
    for c in args.cycle:
        if c not in _cycles.builtin_names() and pathlib.Path(c).is_file():
            files.append(pathlib.Path(c))
    return files


def _figure_suffixes() -> list[str]:
    from matplotlib.backend_bases import FigureCanvasBase

    return sorted("." + k for k in FigureCanvasBase.get_supported_filetypes())


def _check_solve_outputs(args) -> None:
    """Refuse, before solving, an ``--out`` or ``--plot`` that cannot be written (one line, exit 2)."""
    if not (args.out or args.plot):
        return
    inputs = _input_files(args)
    if args.out:
        _atomic.check_writable_file(args.out, "--out", inputs=inputs)
    if args.plot:
        if args.out and pathlib.Path(args.plot).resolve() == pathlib.Path(args.out).resolve():
            raise ParameterError(f"--plot and --out name the same file {args.plot!r}; give two file names")
        _atomic.check_writable_file(args.plot, "--plot", inputs=inputs, suffixes=_figure_suffixes())


def _digest(path) -> str | None:
    try:
        return _atomic.file_digest(path)[1]
    except OSError:
        return None


def _compare_manifest(args, methods) -> dict:
    """What ``compare --out``'s manifest.json records of the run (beside the version, time, files)."""
    problem = problem_path(args.problem)
    cycles = []
    for c in args.cycle:
        if c not in _cycles.builtin_names() and pathlib.Path(c).is_file():
            cycles.append({"path": str(pathlib.Path(c).absolute()), "sha256": _digest(c)})
        else:
            cycles.append({"builtin": c})
    return {"command": "compare", "argv": list(args.argv or []),
            "inputs": {"problem": {"path": str(problem.absolute()), "sha256": _digest(problem)}, "cycles": cycles},
            "options": {"mode": args.mode, "methods": methods, "cap_power": bool(args.cap_power),
                        "ecms_factors": args.ecms_factors}}


def _save_comparison(c, args, methods) -> dict:
    """Write the comparison into ``args.out``, built in a fresh folder swapped in whole."""
    with _writing("--out", args.out), _atomic.replace_folder(args.out, _compare_manifest(args, methods)) as stage:
        paths = c.save(stage)
        paths["manifest"] = stage / _atomic.MANIFEST
    return _atomic.relocate(paths, stage, args.out)


def _compare(args) -> int:
    from .compare import compare

    if args.out:
        _atomic.check_replaceable_folder(args.out, "--out", inputs=_input_files(args))
    t0 = time.perf_counter()
    problem = load_problem(args.problem, cycle=args.cycle, mode=args.mode, cap_power=args.cap_power,
                           params=_params_of(args))
    factors = None
    if args.ecms_factors:
        try:
            factors = tuple(float(x) for x in args.ecms_factors.split(","))
            assert len(factors) == 2
        except (ValueError, AssertionError):
            from .errors import ParameterError

            raise ParameterError(f"--ecms-factors takes S_DIS,S_CHG (two numbers), got {args.ecms_factors!r}") from None
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    from .ocp import OCP

    if isinstance(problem, OCP):
        from .ocp.compare import default_methods

        if args.methods == cm_default_methods():
            methods = list(default_methods(problem))
        c = compare(problem, methods)
        paths = _save_comparison(c, args, methods) if args.out else {}
        if args.json:
            print(_json.dumps({"problem": c.problem, "wall_s": c.wall_s, "states": list(c.states),
                               "methods": {r["method"]: {k: v for k, v in r.items() if k != "method"}
                                           for r in c.table.to_dict("records")},
                               "costate_checks": c.costate.checks.to_dict("records") if c.costate is not None else None,
                               "files": {k: str(v) for k, v in paths.items()}}))
        elif not args.quiet:
            print(c.to_markdown())
            if c.costate is not None:
                print(c.costate.to_markdown())
            for k, v in paths.items():
                print(f"  {k:16s} {v}")
        return _compare_status(c)
    c = compare(problem, methods, ecms_factors=factors)
    paths = _save_comparison(c, args, methods) if args.out else {}
    if args.json:
        out = {
            "problem": c.problem, "wall_s": c.wall_s, "sweep_s": c.sweep_s, "total_s": time.perf_counter() - t0,
            "figure": c.table.attrs.get("figure"),
            "methods": {r["method"]: {k: v for k, v in r.items() if k != "method"} for r in c.table.to_dict("records")},
            "costate_checks": c.costate.checks.to_dict("records") if c.costate is not None else None,
            "files": {k: str(v) for k, v in paths.items()},
        }
        print(_json.dumps(out))
    elif not args.quiet:
        print(c.to_markdown())
        if c.costate is not None:
            print(c.costate.to_markdown())
        for k, v in paths.items():
            print(f"  {k:16s} {v}")
    return _compare_status(c)


def _compare_status(c) -> int:
    """Exit 3, with one line on stderr, if a method's Solution is invalid (it re-checks itself: the
    bounds left, a figure not finite); the comparison was printed and written all the same."""
    bad = [(m, sol.status) for m, sol in c.solutions.items() if not sol.success]
    if not bad:
        return EXIT_OK
    print("hevoc: solver failed: " + _one_line("; ".join(f"{m}: {status}" for m, status in bad)), file=sys.stderr)
    return EXIT_SOLVER_FAILED


def _ocp_options(args, problem) -> dict:
    """Options of a method on a general OCP from the command line."""
    from .errors import ParameterError

    from .solve import OCP_METHODS

    if args.method not in OCP_METHODS:
        return {}  # hevoc.solve says which methods the model has (and why a one-state one is not)
    # only what the command line gives: hevoc.solve takes the problem's own settings of the method (the
    # P2 file's whole [dp] table: its grids and the split's refinement) for the rest
    opts = _given(args, options_for("ocp", args.method), "ocp")
    if args.method == "dp":
        opts.pop("grid", None)  # --grid STATE=N items, parsed below
        grid = {}
        for item in args.grid:
            name, _, value = item.partition("=")
            state = problem.state_names[problem.index(name)]  # an unknown state: named, with the nearest
            try:
                grid[state] = int(value)
            except ValueError:
                raise ParameterError(f"--grid takes STATE=N (N an integer), got {item!r}") from None
        if grid:
            opts["grid"] = grid
        return opts
    if args.method in ("ecms", "iecms"):
        costate = {}
        for item in args.costate:
            name, _, value = item.partition("=")
            state = problem.state_names[problem.index(name)]
            try:
                costate[state] = float(value)
            except ValueError:
                raise ParameterError(f"--costate takes STATE=G (G a number of grams per unit), got {item!r}") from None
        if costate:
            opts["costate_g"] = costate
        return opts
    return opts


#: the --json keys of a model with several states, beside the one-state ones (kept for the SOE)
OCP_JSON_KEYS = ("states", "final_state", "lambda0", "lambda_final")


def _print_ocp(s: dict, wall: float) -> None:
    """The text summary of a solution on a model with several states."""
    print(f"{s['problem']}  ({s['n_steps']} steps, method {s['method']}, states {', '.join(s['states'])})")
    print(f"  fuel            {s['fuel_g']:12.3f} g")
    print(f"  cost            {s['cost_g']:12.3f} g-equivalent")
    for k in s["states"]:
        print(f"  {k:15s} {s['initial_state'][k]:.4f} -> {s['final_state'][k]:.4f}   "
              f"co-state lambda0 {s['lambda0'][k]:.6g} {s['cost_unit']}/unit, lambda(tf) {s['lambda_final'][k]:.6g}")
    if s.get("unmet_energy_J"):
        print(f"  UNMET request   {s['unmet_energy_J'] / 3.6e6:12.4f} kWh (capped at {s['capped_steps']} step(s))")
    print(f"  solver          {s['status']}, {s['iterations']} iterations, {wall:.3f} s wall")
    if not s["success"]:
        print("  NOT A VALID SOLUTION (see the status)")


def _print_series(s: dict, wall: float) -> None:
    """The text summary of a one-state solution."""
    d = s.get("diagnostics", {})
    print(f"{s['problem']}  ({s['n_steps']} steps, method {s['method']}"
          + (f", {d.get('transcription')}" if d.get("transcription") else "") + ")")
    print(f"  fuel            {s['fuel_g']:12.3f} g")
    print(f"  fuel corrected  {s['fuel_corrected_g']:12.3f} g")
    print(f"  cost            {s['cost_g']:12.3f} g-equivalent"
          + (f"  ({s['cost_usd']:.3f} USD)" if s.get("cost_usd") is not None else ""))
    print(f"  SOE             {s['zeta_initial']:.4f} -> {s['zeta_final']:.4f}")
    lam0, lamf = (f"{v:.2f} g" if v is not None and v == v else "none" for v in (s["lambda0_g"], s["lambda_final_g"]))
    print(f"  co-state        lambda0 {lam0}, lambda(tf) {lamf}")
    if (s.get("brake_energy_J") or 0) > 1.0:
        print(f"  friction brakes {s['brake_energy_J'] / 3.6e6:12.4f} kWh")
    if s.get("unmet_energy_J"):
        print(f"  UNMET request   {s['unmet_energy_J'] / 3.6e6:12.4f} kWh (capped)")
    if d.get("solve_time"):
        t = d["solve_time"]
        print(f"  horizon solves  {d['solves']} ({d['failed_solves']} failed), {t['median_ms']:.1f} / {t['p95_ms']:.1f} / "
              f"{t['max_ms']:.1f} ms median / p95 / max")
    if s["method"] == "dp":
        print(f"  grid            {d['grid_soe']} SOE x {d['grid_control']} controls, "
              f"{d['arc_evaluations'] / 1e6:.2f} M arcs, cost-to-go {d['memory_value_function_MB']:.1f} MB, "
              f"peak RSS {d['peak_rss_MB']:.0f} MB")
        print(f"  solver          {s['status']}, {wall:.3f} s wall")
    else:
        print(f"  solver          {s['status']}, {s['iterations']} iterations, {wall:.3f} s wall")
    if not s["success"]:
        print("  NOT A VALID SOLUTION (see the status)")


def _solve(args) -> int:
    from ._checks import is_ocp

    _check_solve_outputs(args)
    t0 = time.perf_counter()
    problem = load_problem(args.problem, cycle=args.cycle, mode=args.mode, cap_power=args.cap_power,
                           params=_params_of(args))
    several = is_ocp(problem)
    opts = _ocp_options(args, problem) if several else _method_options(args)
    if getattr(args, "save_policy", None) and not several:
        opts = _trained_policy(args, problem, opts)
    sol = solve(problem, method=args.method, **opts)
    wall = time.perf_counter() - t0
    sol.scalars["wall_s"] = wall
    summary = sol.summary()
    if args.out:
        with _writing("--out", args.out):
            sol.to_csv(args.out)
    if args.plot:
        _write_figure(sol, args.plot)
    if args.json:
        out = {k: summary.get(k) for k in JSON_KEYS + (OCP_JSON_KEYS if several else ())}
        out.update({k: v for k, v in summary.items() if k not in out})
        print(_json.dumps(out))
    elif not args.quiet:  # the figures as computed (a NaN prints as nan)
        (_print_ocp if several else _print_series)(sol.scalars, wall)
        for what, path in (("table", args.out), ("figure", args.plot)):
            if path:
                print(f"  {what:15s} {path}")
    # every Solution re-checks itself (bounds left, a figure not finite): an invalid one exits as
    # a failed solve, with its status on stderr
    if not summary["success"]:
        print(f"hevoc: solver failed: {summary['method']} on {summary['problem']}: {_one_line(summary['status'])}",
              file=sys.stderr)
        return EXIT_SOLVER_FAILED
    return EXIT_OK


def _trained_policy(args, problem, opts) -> dict:
    """``--save-policy``: train the SDP policy, write it, and run it (the options without the training ones)."""
    from .options import SDPOptions
    from .sdp import train_policy

    if opts.get("policy") is not None:
        raise ParameterError("--save-policy writes a policy it trains; with --policy nothing is trained")
    _atomic.check_writable_file(args.save_policy, "--save-policy", inputs=_input_files(args), suffixes=[".npz"])
    train = SDPOptions.from_kwargs(opts).kwargs()
    train.pop("policy")
    cycles = train.pop("train_cycles")
    policy = train_policy(problem, cycles, **train)
    with _writing("--save-policy", args.save_policy):
        policy.save(args.save_policy)
    return {"policy": policy}


def _write_figure(sol, path) -> None:
    """Draw the solution's figure into ``path`` atomically (the format from the extension)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = sol.plot()
    try:
        with _writing("--plot", path, (OSError, ValueError, RuntimeError)), _atomic.write_file(path, "wb") as fh:
            fig.savefig(fh, dpi=120, format=pathlib.Path(path).suffix.lstrip(".").lower())
    finally:
        plt.close(fig)


@contextlib.contextmanager
def _writing(what: str, path, errors=(OSError,)):
    """An output that cannot be written (a full disk; for a figure also a backend that fails): one
    line (:class:`~hevoc.errors.OutputError`); the atomic writers leave the previous file as it was."""
    try:
        yield
    except errors as exc:
        if isinstance(exc, HevocError):
            raise
        reason = (exc.strerror if isinstance(exc, OSError) and exc.strerror else
                  str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__)
        raise OutputError(f"{what} {str(path)!r} could not be written ({reason}); "
                          "what was there before is unchanged") from None


def _cycles_cmd(args) -> int:
    import numpy as np

    from .components.vehicle import power_request

    model = build_model(read_problem_file(args.problem))
    rows = []
    for name in _cycles.builtin_names():
        cyc = _cycles.load(name)
        rl = power_request(cyc, model.vehicle, model.traction, cap=True)
        rows.append({
            "name": name,
            "steps": cyc.n_steps,
            "duration_s": cyc.duration_s,
            "distance_km": cyc.distance_m / 1000,
            "max_speed_kmh": float(np.max(cyc.speed_mps)) * 3.6,
            "peak_request_kW": float(np.max(rl.P_req_W)) / 1000,
        })
    if args.json:
        print(_json.dumps(rows))
        return 0
    print(f"{'name':8s} {'steps':>6s} {'duration':>9s} {'distance':>9s} {'v max':>8s} {'peak request':>13s}")
    for r in rows:
        print(f"{r['name']:8s} {r['steps']:6d} {r['duration_s']:7.0f} s {r['distance_km']:6.2f} km "
              f"{r['max_speed_kmh']:5.1f} km/h {r['peak_request_kW']:8.1f} kW")
    print(f"(peak electric request with the vehicle of '{args.problem}')")
    return 0


def _one_line(exc) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= 2000 else text[:1997] + "..."


def _stdout_closed() -> None:
    """Standard output was closed by the reader (``| head``): point it at the null device so that
    Python's final flush does not fail again."""
    try:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, sys.stdout.fileno())
        os.close(fd)
    except (OSError, ValueError, AttributeError):
        pass


class _Interrupts:
    """Ctrl-C while :func:`main` runs: noted, then raised as usual (``KeyboardInterrupt``). CasADi
    turns an interrupt during Ipopt into a failed solve and prints a warning: the note tells main
    it was Ctrl-C, and what is written on stderr after it is dropped (the one line is main's)."""

    def __init__(self):
        self.seen = False
        self._previous = None
        self._stderr = None

    def _handler(self, signum, frame):
        if not self.seen:
            self.seen = True
            self._stderr, sys.stderr = sys.stderr, io.StringIO()
        raise KeyboardInterrupt

    def __enter__(self):
        try:
            if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:  # an ignored SIGINT stays ignored
                self._previous = signal.signal(signal.SIGINT, self._handler)
        except ValueError:  # not the main thread: nothing to install
            self._previous = None
        return self

    def __exit__(self, *exc):
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
        if self._stderr is not None:
            sys.stderr = self._stderr
        return False


def main(argv=None) -> int:
    """Run the command line (``argv`` without the program name; ``sys.argv[1:]`` if None) and
    return the exit status: 0 success, 2 a user mistake, 3 a failed solve, 130 interrupted
    (Ctrl-C), 141 standard output closed by its reader."""
    from . import _interrupt

    _interrupt.release_import()  # the modules have loaded: from here on _Interrupts handles Ctrl-C
    rc = None
    with _Interrupts() as interrupts:
        try:
            rc = _main(argv, interrupts)
        except KeyboardInterrupt:
            rc = None
        except BaseException:
            if not interrupts.seen:
                raise
            rc = None
    if rc is None or interrupts.seen:
        print("hevoc: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    return rc


def _main(argv, interrupts) -> int:
    try:
        args = _parser().parse_args(argv)
        args.argv = list(sys.argv[1:] if argv is None else argv)
        from .settings import settings

        with settings.override(progress=False) if getattr(args, "quiet", False) else contextlib.nullcontext():
            if args.command == "solve":
                rc = _solve(args)
            elif args.command == "compare":
                rc = _compare(args)
            elif args.command == "params":
                rc = _params_cmd(args)
            elif args.command == "sweep":
                rc = _sweep_cmd(args)
            else:
                rc = _cycles_cmd(args)
        sys.stdout.flush()
        return rc
    except SolverError as exc:
        if interrupts.seen:  # Ipopt stopped by Ctrl-C (CasADi reports it as a failed solve)
            raise KeyboardInterrupt from None
        print(f"hevoc: solver failed: {_one_line(exc)}", file=sys.stderr)
        return EXIT_SOLVER_FAILED
    except HevocError as exc:
        if interrupts.seen:
            raise KeyboardInterrupt from None
        print(f"hevoc: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USER_ERROR
    except BrokenPipeError:
        _stdout_closed()
        return EXIT_BROKEN_PIPE


if __name__ == "__main__":
    sys.exit(main())
