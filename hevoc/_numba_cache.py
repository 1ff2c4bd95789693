"""numba's on-disk cache, made to heal: a damaged cache file is removed and the function recompiled.

numba (``numba/core/caching.py``) keeps each ``@njit(cache=True)`` function in an index file
(``<function>-<line>.pyXY.nbi``: the numba version, then a pickle of the source stamp and the
overloads) and one data file per signature (``...<n>.nbc``: a pickle of the compiled library),
loaded by ``FunctionCache.load_overload`` whenever the function is first called with a signature.
A truncated or altered file there raises (``UnpicklingError``, ``EOFError``, an LLVM error) on every
later run, or loads machine code that is not what was compiled.

:func:`njit` is ``numba.njit``; with ``cache=True`` the function gets a :class:`HealingCache`
instead of numba's ``FunctionCache``:

- its files carry a header with the SHA-256 of their content (written as
  ``<function>-<line>.pyXY.hevoc.nbi`` and ``...hevoc.<n>.nbc``, so numba's own loader never reads
  them and an older hevoc never reads numba's), checked before unpickling;
- each file is written to a temporary name in the same folder, flushed, ``fsync``-ed and renamed
  (:func:`hevoc._atomic.write_file`), so no process reads a file still being written; a data
  file is named by a digest of its overload's key and written before the index names it, so two
  processes compiling one function at once (test workers on a cold cache) never make the index
  point to the other's library (:meth:`_CheckedCacheFile.save`);
- any failure to load (a damaged file, a pickle of another numba, a library LLVM refuses) removes
  the function's damaged files (all of them if none is visibly damaged), logs one line on the
  ``hevoc.cache`` logger, and lets numba compile the function again and save it afresh;
- a failure to save is logged and ignored (the cache is an optimisation).

A kernel module uses it by one import, ``from ._numba_cache import njit`` (``prange`` is here too).

Examples
--------
>>> from hevoc.ocp.dp import kernels          # its kernels: @njit(cache=True) from this module
>>> type(kernels._locate._cache).__name__
'HealingCache'
>>> njit(lambda x: 2 * x)(21)                 # without cache=True: numba.njit itself
42
"""

from __future__ import annotations

import hashlib
import io
import logging
import os
import pickle

import numba
from numba import prange
from numba.core.caching import FunctionCache, IndexDataCacheFile

from . import _atomic

__all__ = ["njit", "prange", "HealingCache", "CorruptCacheFile", "fingerprint", "distinct_name"]

_LOG = logging.getLogger("hevoc.cache")
#: the first bytes of every file a HealingCache writes (then 32 bytes of SHA-256, then the content)
MAGIC = b"HEVOCNB1"


class CorruptCacheFile(Exception):
    """A cache file whose header or checksum does not match its content."""


def _seal(payload: bytes) -> bytes:
    return MAGIC + hashlib.sha256(payload).digest() + payload


def _unseal(raw: bytes, path) -> bytes:
    head = len(MAGIC) + 32
    if len(raw) < head or raw[:len(MAGIC)] != MAGIC:
        raise CorruptCacheFile(f"{path}: no hevoc header (truncated or foreign)")
    payload = raw[head:]
    if hashlib.sha256(payload).digest() != raw[len(MAGIC):head]:
        raise CorruptCacheFile(f"{path}: checksum mismatch ({len(raw)} bytes)")
    return payload


class _CheckedCacheFile(IndexDataCacheFile):
    """numba's index and data files, each with a checksummed header and written atomically."""

    def __init__(self, cache_path, filename_base, source_stamp):
        super().__init__(cache_path, filename_base, source_stamp)
        self._index_name = f"{filename_base}.hevoc.nbi"
        self._index_path = os.path.join(cache_path, self._index_name)
        self._data_name_pattern = f"{filename_base}.hevoc.{{number:d}}.nbc"
        self._data_prefix = f"{filename_base}.hevoc."

    def files(self) -> list[str]:
        """Paths of this function's index and data files that exist."""
        try:
            names = os.listdir(self._cache_path)
        except OSError:
            return []
        return [os.path.join(self._cache_path, n) for n in names
                if n == self._index_name or (n.startswith(self._data_prefix) and n.endswith(".nbc"))]

    def _open_for_write(self, filepath):
        # temporary files of this function left by a killed process (an hour old) go first
        _atomic.clean_stale(self._cache_path, f".{self._data_prefix}*.tmp")
        return _atomic.write_file(filepath, "wb")

    def save(self, key, data):
        """Save one overload: its data file, named by a digest of ``key``, first, then the index.

        numba names a new data file by the first number its index does not use and writes the index
        before the data. Two processes compiling two signatures of one function at once (two test
        workers on a cold cache) then both pick number 1: the index of one can end up pointing to
        the library the other wrote (a function loaded for another signature), and a reader can see
        an index entry whose data file is not written yet. Here each key has its own file (equal
        keys: the same compiled function), written before an index names it: two writers can only
        lose one index entry (that overload is compiled and saved again by the next process)."""
        digest = hashlib.sha256(pickle.dumps(key, protocol=4)).digest()
        name = self._data_name(int.from_bytes(digest[:6], "big"))
        self._save_data(name, data)
        overloads = self._load_index()
        if overloads.get(key) != name:
            overloads[key] = name
            self._save_index(overloads)

    def _save_index(self, overloads):
        payload = pickle.dumps(self._version, protocol=-1) + self._dump((self._source_stamp, overloads))
        with self._open_for_write(self._index_path) as f:
            f.write(_seal(payload))

    def _load_index(self):
        try:
            with open(self._index_path, "rb") as f:
                raw = f.read()
        except FileNotFoundError:
            return {}
        stream = io.BytesIO(_unseal(raw, self._index_path))
        if pickle.load(stream) != self._version:
            return {}  # another numba's: not unpickled further, overwritten on save
        stamp, overloads = pickle.loads(stream.read())
        return overloads if stamp == self._source_stamp else {}

    def _save_data(self, name, data):
        with self._open_for_write(self._data_path(name)) as f:
            f.write(_seal(self._dump(data)))

    def _load_data(self, name):
        path = self._data_path(name)
        with open(path, "rb") as f:
            raw = f.read()
        return pickle.loads(_unseal(raw, path))


def fingerprint(obj) -> bytes:
    """A digest of what numba compiles into a function that captures ``obj`` (a closure's cell
    contents), the same in every process: a jitted function by its Python function, options and
    generated source (``__hevoc_source__``, set by :func:`hevoc.numeric.compiled_scalar`); a Python
    function by its module, name, bytecode and constants, its closure and the globals it reads
    (numba freezes them as constants; of a hevoc module read as ``K.name``, the attributes named in
    the code too); numbers, strings, tuples and arrays by value. numba's own key
    pickles the cells, and a jitted function pickles with a per-process id: its closures never hit
    the disk cache. Anything else falls back to that pickle (a miss, never a wrong hit)."""
    h = hashlib.sha256()
    _feed(h, obj, set())
    return h.digest()


def _feed(h, obj, seen) -> None:
    import types

    import numpy as np
    from numba.core.dispatcher import Dispatcher

    if obj is None or isinstance(obj, (bool, int, float, complex, str, bytes)):
        h.update(f"{type(obj).__name__}:{obj!r};".encode())
    elif isinstance(obj, (tuple, list)):
        h.update(f"{type(obj).__name__}[{len(obj)}](".encode())
        for item in obj:
            _feed(h, item, seen)
        h.update(b")")
    elif isinstance(obj, np.ndarray):
        h.update(f"array:{obj.dtype.str}:{obj.shape};".encode())
        h.update(np.ascontiguousarray(obj).tobytes())
    elif isinstance(obj, np.generic):
        h.update(f"{obj.dtype.str}:{obj.item()!r};".encode())
    elif isinstance(obj, types.ModuleType):
        h.update(f"module:{obj.__name__};".encode())
    elif isinstance(obj, Dispatcher):
        h.update(f"jit:{sorted(obj.targetoptions.items())!r}".encode())
        _feed(h, obj.py_func, seen)
    elif isinstance(obj, types.FunctionType):
        if id(obj) in seen:  # recursion: named once
            h.update(f"again:{obj.__module__}.{obj.__qualname__};".encode())
            return
        seen.add(id(obj))
        h.update(f"function:{obj.__module__}.{obj.__qualname__};".encode())
        source = getattr(obj, "__hevoc_source__", None)
        if source is not None:
            h.update(source.encode())
        _feed_code(h, obj.__code__)
        cells = tuple(c.cell_contents for c in obj.__closure__ or ())
        _feed(h, cells, seen)
        names = _names(obj.__code__)
        for name in sorted(names):
            if name in obj.__globals__:
                h.update(f"global:{name}=".encode())
                value = obj.__globals__[name]
                _feed(h, value, seen)
                if isinstance(value, types.ModuleType) and value.__name__.split(".")[0] == "hevoc":
                    # hevoc's own module read as ``K.name``: what it holds under the names the
                    # code reads (a jitted function of another file, a constant) is compiled in too
                    for attr in sorted(names):
                        item = vars(value).get(attr)
                        if isinstance(item, _COMPILED_IN) or isinstance(item, (Dispatcher, types.FunctionType)):
                            h.update(f"attr:{attr}=".encode())
                            _feed(h, item, seen)
    elif isinstance(obj, (types.BuiltinFunctionType, type)):
        h.update(f"builtin:{getattr(obj, '__module__', '')}.{obj.__qualname__};".encode())
    else:
        from numba.core.serialize import dumps

        h.update(dumps(obj))


#: values numba compiles into a function as constants (the rest of a module's attributes is not read)
_COMPILED_IN = (bool, int, float, complex, str, bytes)


def _feed_code(h, code) -> None:
    import types

    h.update(code.co_code)
    h.update(repr(code.co_names).encode())
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            _feed_code(h, const)
        else:
            h.update(f"{type(const).__name__}:{const!r};".encode())


def _names(code) -> set:
    import types

    out = set(code.co_names)
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            out |= _names(const)
    return out


def _damaged(path) -> bool:
    try:
        with open(path, "rb") as f:
            _unseal(f.read(), path)
    except FileNotFoundError:
        return False
    except (OSError, CorruptCacheFile):
        return True
    return False


class HealingCache(FunctionCache):
    """numba's per-function disk cache that recovers from damaged files (see the module notes)."""

    def __init__(self, py_func):
        super().__init__(py_func)
        self._cache_file = _CheckedCacheFile(self._cache_path, self._impl.filename_base,
                                             self._impl.locator.get_source_stamp())

    def _index_key(self, sig, codegen):
        """numba's key (the signature, the machine, the bytecode), with the closure's cells by
        :func:`fingerprint`: a kernel made by a factory (the model's functions captured) is found
        again by the next process that makes it from the same model."""
        if self._py_func.__closure__ is None:
            return super()._index_key(sig, codegen)
        cells = tuple(c.cell_contents for c in self._py_func.__closure__)
        return (sig, codegen.magic_tuple(), (hashlib.sha256(self._py_func.__code__.co_code).hexdigest(),
                                             fingerprint(cells).hex()))

    def load_overload(self, sig, target_context):
        """numba's load; on any failure the damaged files are removed and None returned (numba
        then compiles the function and saves it again)."""
        try:
            return super().load_overload(sig, target_context)
        except Exception as exc:  # noqa: BLE001 - whatever a damaged file raises, the remedy is the same
            self._heal(exc)
            return None

    def save_overload(self, sig, data):
        """numba's save; a failure is logged, not raised (the function is compiled either way)."""
        try:
            super().save_overload(sig, data)
        except Exception as exc:  # noqa: BLE001
            _LOG.warning("hevoc: numba cache of %s not saved (%s: %s)", self._py_func.__qualname__,
                         type(exc).__name__, str(exc)[:200])

    def _heal(self, exc: Exception) -> list[str]:
        files = self._cache_file.files()
        bad = [p for p in files if _damaged(p)] or files
        removed = []
        for p in bad:
            try:
                os.unlink(p)
                removed.append(p)
            except OSError:
                pass
        _LOG.warning("hevoc: numba cache of %s could not be loaded (%s: %s); removed %d file(s), recompiling",
                     self._py_func.__qualname__, type(exc).__name__, str(exc).splitlines()[0][:160] if str(exc) else "",
                     len(removed))
        return removed


def distinct_name(func) -> None:
    """Give a closure (a kernel made by a factory) a name of its own: its qualified name with the
    :func:`fingerprint` of its cells. numba names a compiled function's symbols by its module, its
    name and a counter of the process; two kernels of one factory loaded from the disk cache (each
    compiled by another process, where each got the same count) would define the same symbols, and
    the second would run the first one's code. Different captured functions now give different
    names; equal ones give equal code."""
    if func.__closure__ is not None and "__hevoc_named__" not in func.__dict__:
        cells = tuple(c.cell_contents for c in func.__closure__)
        func.__qualname__ = f"{func.__qualname__}_{fingerprint(cells).hex()[:16]}"
        func.__hevoc_named__ = True


def njit(*args, **kwargs):
    """``numba.njit``; with ``cache=True`` the function's disk cache is a :class:`HealingCache`.
    A closure gets a name of its own (:func:`distinct_name`) either way.

    Takes what ``numba.njit`` takes (bare ``@njit``, ``@njit(**options)``, ``@njit(signature,
    **options)``: a signature is compiled at once, after the cache is in place).
    """
    if not kwargs.get("cache"):
        if args and len(args) == 1 and callable(args[0]) and not isinstance(args[0], str) and not kwargs:
            distinct_name(args[0])
            return numba.njit(args[0])
        if args:
            return numba.njit(*args, **kwargs)

        def plain(func):
            distinct_name(func)
            return numba.njit(**kwargs)(func)

        return plain
    options = dict(kwargs, cache=False)
    sigs = None
    if args and not (len(args) == 1 and callable(args[0]) and not isinstance(args[0], str)):
        sigs = args[0] if isinstance(args[0], (list, tuple)) else [args[0]]
        args = args[1:]

    def decorate(func):
        distinct_name(func)
        disp = numba.njit(**options)(func)
        disp._cache = HealingCache(disp.py_func)  # what Dispatcher.enable_caching does with FunctionCache
        for sig in sigs or ():
            disp.compile(sig)
        if sigs:
            disp.disable_compile()
        return disp

    if args:
        return decorate(args[0])
    return decorate
