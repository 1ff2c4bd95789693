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

The cache heals itself. A library is compiled in a temporary build folder of the cache (locked
while the compiler runs), ``fsync``-ed and renamed into place, so no process ever loads a file
another one is still writing; then its size and SHA-256 are written atomically beside it
(``<library>.sha256``). Before loading, the library is checked against that record: a truncated
or altered library, a missing or damaged record (a library from an older hevoc, or one whose
record another process has not yet written) all lead to a rebuild instead of a crash. Build
folders older than :data:`STALE_BUILD_S` whose lock no process holds (a killed compile) are
removed before each build.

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

from . import _atomic

try:
    import fcntl
except ImportError:  # not POSIX: build folders are not locked (the age alone says they are stale)
    fcntl = None

__all__ = ["compile_functions", "compile_c", "drop_library", "cache_dir", "library_path"]

_FLAGS = ("-O2", "-shared", "-fPIC")
#: build folders in the cache are named so; one older than STALE_BUILD_S s and not locked is removed
_BUILD_PREFIX = ".build-"
_LOCK = ".lock"
STALE_BUILD_S = 3600.0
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
    lib, reason = _library(code, cc, key, tag)
    if lib is None:
        return functions, reason
    try:
        loaded = [ca.external(f.name(), str(lib)) for f in functions]
    except RuntimeError as exc:
        # a verified library CasADi cannot load (a foreign one): drop it (the next process compiles it again)
        _drop(lib)
        return functions, _fail(key, f"virtual machine: loading {lib.name} failed ({str(exc).strip()[:200]})")
    _LOADED[key] = loaded
    return loaded, "compiled"


def compile_c(code: str, tag: str):
    """``(path, how)``: the shared library of the plain C source ``code`` (compiled once per
    machine into the cache, by the SHA-256 of the code, the compiler, the flags and the platform;
    verified and healed as the libraries of :func:`compile_functions` are), or ``(None, reason)``
    (compiling off, no C compiler, a failed build). The caller loads it (``ctypes.CDLL``)."""
    from .settings import settings

    if not settings.compiling:
        return None, "HEVOC_COMPILE=0" if settings.compile_kernels is None else "hevoc.settings.compile_kernels is False"
    cc = _compiler()
    if cc is None:
        return None, "no C compiler on the PATH"
    stamp = "\0".join([code, cc, " ".join(_FLAGS), platform.machine(), platform.system()])
    key = hashlib.sha256(stamp.encode()).hexdigest()[:24]
    if key in _FAILED:
        return None, _FAILED[key]
    return _library(code, cc, key, tag)


def _library(code: str, cc: str, key: str, tag: str):
    """``(path, "compiled")`` of the verified library of cache key ``key`` (built if missing or
    damaged), or ``(None, reason)``."""
    folder = cache_dir()
    lib = library_path(key, tag)
    if lib.exists() and not _owned(lib):
        return None, _fail(key, f"virtual machine: {lib} is not this user's (not loaded)")
    if not _verified(lib):
        try:
            folder.mkdir(mode=0o700, parents=True, exist_ok=True)
            _clean_stale_builds(folder)
            reason = _build(code, cc, lib)
        except (OSError, subprocess.SubprocessError) as exc:
            return None, _fail(key, f"virtual machine: compiling failed ({exc})")
        if reason:
            return None, _fail(key, reason)
    return lib, "compiled"


def drop_library(lib) -> None:
    """Remove the library ``lib`` and its record (one that fails to load: the next use rebuilds it)."""
    _drop(Path(lib))


def _build(code: str, cc: str, lib: Path) -> str | None:
    """Compile ``code`` into ``lib`` (in a locked temporary folder of the cache, then renamed into
    place, then its sidecar); returns the reason of a failure, None on success."""
    build = Path(tempfile.mkdtemp(prefix=_BUILD_PREFIX, dir=lib.parent))
    try:
        with open(build / _LOCK, "w") as lock:
            if fcntl is not None:
                fcntl.flock(lock, fcntl.LOCK_EX)  # held while compiling: the folder is in use
            src = build / "k.c"
            src.write_text(code)
            out = build / "k.so"
            run = subprocess.run([cc, *_FLAGS, str(src), "-o", str(out), "-lm"],
                                 capture_output=True, text=True, timeout=600)
            if run.returncode != 0:
                return f"virtual machine: {Path(cc).name} failed ({run.stderr.strip()[:200]})"
            with open(out, "rb") as fh:
                os.fsync(fh.fileno())
            size, digest = _atomic.file_digest(out)
            os.replace(out, lib)  # atomic: no process ever sees a partial library under this name
            _atomic.fsync_folder(lib.parent)
            # the sidecar last: a library without a matching one is never loaded
            _atomic.write_text(_sidecar(lib), f"{size} {digest}\n")
    finally:
        shutil.rmtree(build, ignore_errors=True)
    return None


def _sidecar(lib: Path) -> Path:
    """The file beside ``lib`` recording its size and SHA-256 (``"<bytes> <hex digest>"``)."""
    return lib.with_name(lib.name + ".sha256")


def _verified(lib: Path) -> bool:
    """True if ``lib`` exists and matches the size and SHA-256 of its sidecar. A library without a
    sidecar (being written by another process, or from an older hevoc) or with a damaged one is
    not verified, and is rebuilt."""
    try:
        recorded = _sidecar(lib).read_bytes().split()
        size, digest = int(recorded[0]), recorded[1].decode("ascii")
    except (OSError, ValueError, IndexError, UnicodeDecodeError):
        return False
    try:
        if lib.stat().st_size != size:
            return False
        return _atomic.file_digest(lib) == (size, digest)
    except OSError:
        return False


def _drop(lib: Path) -> None:
    for p in (_sidecar(lib), lib):
        try:
            p.unlink()
        except OSError:
            pass


def _locked(folder: Path) -> bool:
    """True if a process holds the lock of the build folder ``folder`` (it is compiling)."""
    if fcntl is None:
        return False
    try:
        with open(folder / _LOCK, "a") as fh:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                return True
            fcntl.flock(fh, fcntl.LOCK_UN)
            return False
    except OSError:
        return False


def _clean_stale_builds(folder: Path) -> list[Path]:
    """Remove the build folders older than :data:`STALE_BUILD_S` whose lock no process holds (left by
    a killed compile) and stray temporary files of the atomic writes; returns what was removed."""
    removed = _atomic.clean_stale(folder, _BUILD_PREFIX + "*", STALE_BUILD_S, locked=_locked)
    removed += _atomic.clean_stale(folder, ".*.tmp", STALE_BUILD_S)
    # the build folders of earlier hevoc versions (tempfile's "tmp*", holding k.c / k.so only)
    removed += _atomic.clean_stale(folder, "tmp*", STALE_BUILD_S, locked=lambda p: not p.is_dir() or any(
        q.name not in ("k.c", "k.so") for q in p.iterdir()))
    return removed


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
