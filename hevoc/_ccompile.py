"""CasADi Functions compiled to C (CasADi's code generator + the machine's C compiler), cached.

:func:`compile_functions` writes the given SX Functions into one C file with
``casadi.CodeGenerator``, compiles it to a shared library with the C compiler (``$CC``, else
``cc``/``gcc``/``clang`` on the PATH) and loads each Function back with ``casadi.external``.
The library is cached under ``$HEVOC_CACHE_DIR`` (default ``~/.cache/hevoc``) by the SHA-256 of
the generated code and the compiler command, so one model is compiled once per machine.

The compiled Functions evaluate the same expression graphs as the originals (CasADi generates
the code from them; nothing is re-derived). Without a C compiler, or if compiling fails, the
originals are returned with the reason, and callers use CasADi's virtual machine instead.
``HEVOC_COMPILE=0`` in the environment turns compiling off.

Examples
--------
>>> import casadi as ca
>>> x = ca.SX.sym("x")
>>> f = ca.Function("hevoc_doc_square", [x], [x**2 + ca.sqrt(x)])
>>> (g,), how = compile_functions([f])
>>> float(g(4.0)), how in ("compiled", "virtual machine: no C compiler on the PATH",
...                        "virtual machine: HEVOC_COMPILE=0")
(18.0, True)
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

__all__ = ["compile_functions", "cache_dir"]

_FLAGS = ("-O2", "-shared", "-fPIC")
_LOADED: dict[str, list] = {}


def cache_dir() -> Path:
    """Where compiled libraries are kept (``$HEVOC_CACHE_DIR`` or ``~/.cache/hevoc``)."""
    env = os.environ.get("HEVOC_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "hevoc"


def _compiler() -> str | None:
    cc = os.environ.get("CC")
    if cc and shutil.which(cc):
        return shutil.which(cc)
    for name in ("cc", "gcc", "clang"):
        path = shutil.which(name)
        if path:
            return path
    return None


def compile_functions(functions, tag: str = "hevoc", with_jacobian=()):
    """``(compiled Functions, how)``: the Functions compiled to C and loaded, or the originals.

    Parameters
    ----------
    functions : list of casadi.Function
        SX Functions with distinct names.
    tag : str
        Prefix of the library's file name.
    with_jacobian : sequence of int
        Indices of the Functions whose Jacobian (``Function.jacobian()``, named ``jac_<name>``)
        goes into the library too, so CasADi can differentiate the loaded Function.

    Returns
    -------
    list of casadi.Function, str
        ``how`` is ``"compiled"`` or ``"virtual machine: <reason>"``.
    """
    functions = list(functions)
    if os.environ.get("HEVOC_COMPILE", "1") == "0":
        return functions, "virtual machine: HEVOC_COMPILE=0"
    cc = _compiler()
    if cc is None:
        return functions, "virtual machine: no C compiler on the PATH"
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator("hevoc_kernel.c", {"with_header": False})
        for i, f in enumerate(functions):
            cg.add(f)
            if i in with_jacobian:
                cg.add(f.jacobian())
        cg.generate(tmp + os.sep)
        code = Path(tmp, "hevoc_kernel.c").read_text()
    key = hashlib.sha256((code + "\0" + cc + " ".join(_FLAGS)).encode()).hexdigest()[:24]
    if key in _LOADED:
        return _LOADED[key], "compiled"
    folder = cache_dir()
    lib = folder / f"{tag}_{key}.so"
    if not lib.exists():
        try:
            folder.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=folder) as tmp:
                src = Path(tmp, "k.c")
                src.write_text(code)
                out = Path(tmp, "k.so")
                run = subprocess.run([cc, *_FLAGS, str(src), "-o", str(out), "-lm"],
                                     capture_output=True, text=True, timeout=600)
                if run.returncode != 0:
                    return functions, f"virtual machine: {Path(cc).name} failed ({run.stderr.strip()[:200]})"
                os.replace(out, lib)  # atomic: concurrent processes never load a partial file
        except (OSError, subprocess.SubprocessError) as exc:
            return functions, f"virtual machine: compiling failed ({exc})"
    loaded = [ca.external(f.name(), str(lib)) for f in functions]
    _LOADED[key] = loaded
    return loaded, "compiled"
