"""Files and folders written atomically: a reader sees the old content or the new, never a mix.

Every writer of hevoc (the command line's ``--out`` and ``--plot``, :func:`hevoc.compare.write_comparison`,
the C-kernel cache of :mod:`hevoc._ccompile`) goes through this module:

- :func:`write_file` opens a temporary file in the destination's folder (``.<name>.<random>.tmp``),
  hands it to the caller, then flushes it, ``fsync``\\ s it and renames it over the destination
  (``os.replace``: atomic on one file system), and ``fsync``\\ s the folder. An error or a kill before
  the rename leaves the destination as it was (and at most a temporary file, removed on an error).
- :func:`replace_folder` builds a folder's files in a fresh temporary folder beside it and swaps
  it in whole at the end (``renameat2(RENAME_EXCHANGE)`` where Linux has it, else two renames),
  with a ``manifest.json`` listing what is in it: no file of an earlier run stays beside the new
  ones, and an interrupted run leaves the previous folder intact. Calls nest: a writer asked to
  write into a folder that is being built writes into it directly.
- :func:`check_writable_file` and :func:`check_replaceable_folder` say before any work whether a
  path can be written (a parent folder that exists and is writable, not a folder where a file is
  meant, not one of the inputs), as one-line :class:`~hevoc.errors.ParameterError` messages.
- :func:`file_digest` and :func:`clean_stale` serve the caches (size and SHA-256 of a file;
  temporary files and folders left by a killed process).

Examples
--------
>>> import pathlib, tempfile
>>> d = pathlib.Path(tempfile.mkdtemp())
>>> with write_file(d / "a.txt", "w") as fh:
...     _ = fh.write("hello")
>>> (d / "a.txt").read_text(), sorted(p.name for p in d.iterdir())
('hello', ['a.txt'])
"""

from __future__ import annotations

import contextlib
import ctypes
import datetime
import errno
import hashlib
import json
import os
import pathlib
import shutil
import tempfile
import time

from .errors import ParameterError

__all__ = ["write_file", "write_text", "write_bytes", "replace_folder", "check_writable_file",
           "check_replaceable_folder", "file_digest", "clean_stale", "fsync_folder", "relocate", "MANIFEST"]

#: the manifest a folder written by :func:`replace_folder` carries
MANIFEST = "manifest.json"
#: names of files hevoc writes into a comparison folder (a folder holding only these, or a manifest
#: of hevoc, may be replaced whole; ``timing.csv`` is tools/make_results.py's)
_OUTPUT_PATTERNS = ("comparison.*", "costate*.csv", "costate*.md", "costate*.png", "ecms_sweep.csv",
                    "solution_*.csv", "timing.csv", MANIFEST)
#: folders being built by :func:`replace_folder` in this process: staging path -> manifest info
_STAGING: dict[pathlib.Path, dict] = {}


def fsync_folder(folder) -> None:
    """``fsync`` a folder so that a rename inside it is on disk (a no-op where not supported)."""
    try:
        fd = os.open(str(folder), os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def write_file(path, mode: str = "wb", *, encoding: str | None = None, newline: str | None = None):
    """Open a temporary file beside ``path`` for writing; on leaving the block without an error,
    flush, ``fsync`` and rename it to ``path`` (atomic). On an error the temporary file is removed
    and ``path`` keeps its old content.

    Parameters
    ----------
    path : path
        The destination; its folder must exist.
    mode : {"wb", "w"}
        Binary or text.
    encoding, newline : str, optional
        For text mode (default UTF-8).

    Yields
    ------
    file object
    """
    path = pathlib.Path(path)
    if mode not in ("w", "wb"):
        raise ValueError(f"write_file mode must be 'w' or 'wb', got {mode!r}")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    tmp = pathlib.Path(tmp)
    try:
        if mode == "w":
            fh = os.fdopen(fd, "w", encoding=encoding or "utf-8", newline=newline)
        else:
            fh = os.fdopen(fd, "wb")
        with fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        _keep_mode(tmp, path)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    fsync_folder(path.parent)


def _keep_mode(tmp: pathlib.Path, path: pathlib.Path) -> None:
    """Give the temporary file the permissions a plain ``open(path, "w")`` would have given
    (mkstemp makes it 0600): the old file's, else 0666 less the umask."""
    try:
        mode = path.stat().st_mode & 0o777
    except OSError:
        umask = os.umask(0)
        os.umask(umask)
        mode = 0o666 & ~umask
    with contextlib.suppress(OSError):
        os.chmod(tmp, mode)


def write_text(path, text: str) -> pathlib.Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns the path."""
    with write_file(path, "w") as fh:
        fh.write(text)
    return pathlib.Path(path)


def write_bytes(path, data: bytes) -> pathlib.Path:
    """Write ``data`` to ``path`` atomically; returns the path."""
    with write_file(path, "wb") as fh:
        fh.write(data)
    return pathlib.Path(path)


def file_digest(path) -> tuple[int, str]:
    """``(size in bytes, SHA-256 hex digest)`` of the file at ``path``."""
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
            size += len(block)
    return size, h.hexdigest()


def clean_stale(folder, pattern: str, age_s: float = 3600.0, locked=None) -> list[pathlib.Path]:
    """Remove the files and folders of ``folder`` matching ``pattern`` last changed more than
    ``age_s`` seconds ago (left by a killed process); ``locked(path)`` True keeps one (in use).
    Returns what was removed; errors are ignored (another process may clean at the same time)."""
    removed = []
    now = time.time()
    try:
        entries = list(pathlib.Path(folder).glob(pattern))
    except OSError:
        return removed
    for p in entries:
        try:
            if now - p.lstat().st_mtime < age_s or (locked is not None and locked(p)):
                continue
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
            removed.append(p)
        except OSError:
            continue
    return removed


# -- checks before any work -------------------------------------------------------------------
def _same(a: pathlib.Path, b) -> bool:
    try:
        return a.resolve() == pathlib.Path(b).resolve() or (a.exists() and os.path.samefile(a, b))
    except OSError:
        return False


def check_writable_file(path, what: str, *, inputs=(), suffixes=None) -> pathlib.Path:
    """Check that a file can be written at ``path``, before any work.

    Parameters
    ----------
    path : path
    what : str
        How the message names it (e.g. ``"--out"``).
    inputs : sequence of path
        Files the run reads: ``path`` may be none of them.
    suffixes : sequence of str, optional
        The extensions allowed (lower case, with the dot).

    Raises
    ------
    ParameterError
        One line naming the path and what is wrong: an extension not allowed, one of the inputs,
        a folder, a parent folder that does not exist or cannot be written, a file that cannot be
        replaced.
    """
    path = pathlib.Path(path)
    if suffixes is not None and path.suffix.lower() not in suffixes:
        raise ParameterError(f"{what} {str(path)!r}: unknown file extension {path.suffix or '(none)'!r}; "
                             f"valid: {', '.join(suffixes)}")
    for src in inputs:
        if src is not None and _same(path, src):
            raise ParameterError(f"{what} {str(path)!r} is one of the inputs ({src}); give another file name")
    if path.is_dir():
        raise ParameterError(f"{what} {str(path)!r} is a folder; give a file name")
    parent = path.parent
    if not parent.is_dir():
        raise ParameterError(f"{what} {str(path)!r}: the folder {str(parent)!r} does not exist; create it first")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ParameterError(f"{what} {str(path)!r}: the folder {str(parent)!r} is not writable")
    return path


def _replaceable(folder: pathlib.Path) -> str | None:
    """Why ``folder`` may not be replaced whole (None if it may)."""
    entries = list(folder.iterdir())
    if not entries:
        return None
    manifest = folder / MANIFEST
    if manifest.is_file():
        try:
            if json.loads(manifest.read_text(encoding="utf-8")).get("written_by") == "hevoc":
                return None
        except (OSError, ValueError, AttributeError):
            pass
    for p in entries:
        if p.is_dir() or not any(p.match(pat) for pat in _OUTPUT_PATTERNS):
            return f"it holds {p.name!r}, which hevoc did not write"
    return None


def check_replaceable_folder(folder, what: str, *, inputs=()) -> pathlib.Path:
    """Check that ``folder`` can be built afresh and swapped in whole, before any work: its parent
    exists and is writable, it is not a file, it holds no input, and it is new, empty, or holds
    only files hevoc writes (a folder of other files is never replaced).

    Raises
    ------
    ParameterError
        One line naming the folder and what is wrong.
    """
    folder = pathlib.Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ParameterError(f"{what} {str(folder)!r} is a file; give a folder")
    try:
        here = pathlib.Path.cwd().resolve()
        target = folder.resolve()
    except OSError:
        here = target = None
    if target is not None and (target == here or target in here.parents):
        raise ParameterError(f"{what} {str(folder)!r} is the working folder or holds it; give a new folder")
    for src in inputs:
        if src is None:
            continue
        try:
            inside = pathlib.Path(src).resolve().is_relative_to(target)
        except (OSError, TypeError):
            inside = False
        if inside:
            raise ParameterError(f"{what} {str(folder)!r} holds an input ({src}); give another folder")
    parent = folder.parent
    if not parent.is_dir():
        raise ParameterError(f"{what} {str(folder)!r}: the folder {str(parent)!r} does not exist; create it first")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ParameterError(f"{what} {str(folder)!r}: the folder {str(parent)!r} is not writable")
    if folder.is_dir():
        why = _replaceable(folder)
        if why:
            raise ParameterError(f"{what} {str(folder)!r} exists and {why}; give a new or empty folder "
                                 "(hevoc replaces the folder whole)")
    return folder


# -- a folder swapped in whole ----------------------------------------------------------------
_RENAME_EXCHANGE = 2


def _exchange(a: pathlib.Path, b: pathlib.Path) -> bool:
    """Swap two paths atomically (Linux ``renameat2``); False where not available."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    AT_FDCWD = -100
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    rc = fn(AT_FDCWD, os.fsencode(a), AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _fsync_tree(folder: pathlib.Path) -> None:
    for p in folder.rglob("*"):
        if p.is_file():
            with contextlib.suppress(OSError), open(p, "rb") as fh:
                os.fsync(fh.fileno())
    for p in [folder, *[q for q in folder.rglob("*") if q.is_dir()]]:
        fsync_folder(p)


def _version() -> str:
    try:
        from . import __version__
    except ImportError:
        return "unknown"
    return str(__version__)


def _write_manifest(stage: pathlib.Path, info: dict) -> None:
    files = []
    for p in sorted(stage.rglob("*")):
        if p.is_file() and p.name != MANIFEST:
            size, digest = file_digest(p)
            files.append({"name": p.relative_to(stage).as_posix(), "bytes": size, "sha256": digest})
    manifest = {"written_by": "hevoc", "hevoc_version": _version(),
                "time": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                **info, "files": files}
    write_text(stage / MANIFEST, json.dumps(manifest, indent=1, default=str) + "\n")


@contextlib.contextmanager
def replace_folder(folder, manifest: dict | None = None):
    """Build a folder's files in a fresh temporary folder beside it; swap it in whole at the end.

    Parameters
    ----------
    folder : path
        The destination. An existing one is replaced whole (checked with
        :func:`check_replaceable_folder` first); its parent must exist.
    manifest : dict, optional
        What to record in ``manifest.json`` beside the file list, the hevoc version and the time
        (e.g. the inputs and options of the run). A nested call adds its keys to the outer one's.

    Yields
    ------
    pathlib.Path
        The folder to write into (the temporary one; the destination itself in a nested call).
        Paths returned to the caller should name the destination: see :func:`relocate`.
    """
    folder = pathlib.Path(folder)
    for stage, info in _STAGING.items():
        if _same(folder, stage):  # nested: the outer call swaps
            info.update(manifest or {})
            yield folder
            return
    check_replaceable_folder(folder, "output folder")
    parent = folder.parent
    clean_stale(parent, f".{folder.name}.hevoc-*")
    stage = pathlib.Path(tempfile.mkdtemp(prefix=f".{folder.name}.hevoc-", suffix=".new", dir=parent))
    _STAGING[stage] = dict(manifest or {})
    try:
        yield stage
        _write_manifest(stage, _STAGING[stage])
        _fsync_tree(stage)
        os.chmod(stage, 0o777 & ~_umask())
        _swap_in(stage, folder)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    finally:
        _STAGING.pop(stage, None)


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def _swap_in(stage: pathlib.Path, folder: pathlib.Path) -> None:
    """Put ``stage`` where ``folder`` is; the old folder (if any) is removed after."""
    if not folder.exists():
        os.rename(stage, folder)
        fsync_folder(folder.parent)
        return
    if _exchange(stage, folder):  # stage now holds the old folder
        fsync_folder(folder.parent)
        shutil.rmtree(stage, ignore_errors=True)
        return
    old = folder.with_name(f".{folder.name}.hevoc-{os.getpid()}.old")
    os.rename(folder, old)
    os.rename(stage, folder)
    fsync_folder(folder.parent)
    shutil.rmtree(old, ignore_errors=True)


def relocate(paths: dict, stage, folder) -> dict:
    """``paths`` (kind -> path inside ``stage``) with ``stage`` replaced by ``folder``."""
    stage, folder = pathlib.Path(stage), pathlib.Path(folder)
    out = {}
    for k, p in paths.items():
        p = pathlib.Path(p)
        try:
            out[k] = folder / p.relative_to(stage)
        except ValueError:
            out[k] = p
    return out
