"""CasADi Functions compiled to C (CasADi's code generator + the machine's C compiler), cached.

:func:`compile_functions` writes the given SX Functions into one C file with
``casadi.CodeGenerator``, compiles it to a shared library with the C compiler (``$CC``, else
``cc``/``gcc``/``clang`` on the PATH) and loads each Function back with ``casadi.external``.
The library is cached under ``$HEVOC_CACHE_DIR`` (default ``~/.cache/hevoc``, created private to
the user) by the SHA-256 of the generated code, the compiler command, the platform and the
CasADi version, so one model is compiled once per machine; a library not owned by the user, or
writable by others, is not loaded; one that fails to load is deleted. Nothing is evicted: each
distinct model leaves one small library (tens of kB) there. The loaded Functions carry the
first derivatives given by ``with_jacobian`` only.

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
import platform
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

__all__ = ["compile_functions", "cache_dir", "library_path"]

_FLAGS = ("-O2", "-shared", "-fPIC")
_LOADED: dict[str, list] = {}
_FAILED: dict[str, str] = {}


def cache_dir() -> Path:
    """Where compiled libraries are kept (``$HEVOC_CACHE_DIR`` or ``~/.cache/hevoc``)."""
    from .settings import settings

    return settings.cache_path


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
    from .settings import settings

    if not settings.compiling:
        return functions, ("virtual machine: HEVOC_COMPILE=0" if settings.compile_kernels is None
                           else "virtual machine: hevoc.settings.compile_kernels is False")
    cc = _compiler()
    if cc is None:
        return functions, "virtual machine: no C compiler on the PATH"
    code, key = _source(functions, cc, with_jacobian)
    if key in _LOADED:
        return _LOADED[key], "compiled"
    if key in _FAILED:
        return functions, _FAILED[key]
    folder = cache_dir()
    lib = library_path(key, tag)
    if lib.exists() and not _owned(lib):
        return functions, _fail(key, f"virtual machine: {lib} is not this user's (not loaded)")
    if not lib.exists():
        try:
            folder.mkdir(mode=0o700, parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=folder) as tmp:
                src = Path(tmp, "k.c")
                src.write_text(code)
                out = Path(tmp, "k.so")
                run = subprocess.run([cc, *_FLAGS, str(src), "-o", str(out), "-lm"],
                                     capture_output=True, text=True, timeout=600)
                if run.returncode != 0:
                    return functions, _fail(key, f"virtual machine: {Path(cc).name} failed "
                                                 f"({run.stderr.strip()[:200]})")
                os.replace(out, lib)  # atomic: concurrent processes never load a partial file
        except (OSError, subprocess.SubprocessError) as exc:
            return functions, _fail(key, f"virtual machine: compiling failed ({exc})")
    try:
        loaded = [ca.external(f.name(), str(lib)) for f in functions]
    except RuntimeError as exc:
        # a damaged or foreign library: drop it (the next process compiles it again)
        try:
            lib.unlink()
        except OSError:
            pass
        return functions, _fail(key, f"virtual machine: loading {lib.name} failed ({str(exc).strip()[:200]})")
    _LOADED[key] = loaded
    return loaded, "compiled"


def _source(functions, cc, with_jacobian=()):
    """The C code of the library and its cache key."""
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator("hevoc_kernel.c", {"with_header": False})
        for i, f in enumerate(functions):
            cg.add(f)
            if i in with_jacobian:
                cg.add(f.jacobian())
        cg.generate(tmp + os.sep)
        code = Path(tmp, "hevoc_kernel.c").read_text()
    # the library depends on the code, the compiler, the platform and CasADi's runtime it links to
    stamp = "\0".join([code, cc, " ".join(_FLAGS), platform.machine(), platform.system(), ca.__version__])
    return code, hashlib.sha256(stamp.encode()).hexdigest()[:24]


def library_path(key: str, tag: str) -> Path:
    """Where the library of cache key ``key`` lives."""
    return cache_dir() / f"{tag}_{key}.so"


def _owned(path: Path) -> bool:
    """True if ``path`` belongs to this user and only they can write it (it is loaded as code)."""
    st = path.stat()
    return (not hasattr(os, "getuid") or st.st_uid == os.getuid()) and not st.st_mode & 0o022


def _fail(key: str, reason: str) -> str:
    _FAILED[key] = reason  # not retried in this process
    return reason
