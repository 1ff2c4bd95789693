"""Small validation helpers shared by every module."""

from __future__ import annotations

import difflib
import math
import numbers
from collections.abc import Iterable, Mapping

from .errors import ParameterError, UnknownKeyError


def nearest(name: str, valid: Iterable[str]) -> str:
    """Return a ``" (did you mean 'x'?)"`` hint for ``name`` among ``valid``, or ``""``."""
    valid = list(valid)
    match = difflib.get_close_matches(name, valid, n=1, cutoff=0.5)
    if not match:
        lowered = {v.lower(): v for v in valid}
        match = difflib.get_close_matches(name.lower(), list(lowered), n=1, cutoff=0.4)
        match = [lowered[m] for m in match]
    return f" (did you mean '{match[0]}'?)" if match else ""


def reject_unknown(keys: Iterable[str], valid: Iterable[str], where: str) -> None:
    """Raise :class:`UnknownKeyError` for the first key of ``keys`` not in ``valid``."""
    valid = list(valid)
    for key in keys:
        if key not in valid:
            raise UnknownKeyError(
                f"unknown key '{key}' in {where}{nearest(key, valid)}; "
                f"valid keys: {', '.join(sorted(valid))}"
            )


def check_choice(value: str, valid: Iterable[str], what: str) -> str:
    """Return ``value`` if it is one of ``valid``; otherwise raise with the nearest valid one."""
    valid = list(valid)
    if value not in valid:
        raise ParameterError(
            f"unknown {what} '{value}'{nearest(str(value), valid)}; valid: {', '.join(valid)}"
        )
    return value


def finite(value, name: str) -> float:
    """Return ``value`` as a float, raising if it is not a finite real number (a boolean or a
    string is not a number, even one ``float()`` would take)."""
    if isinstance(value, (bool, str, bytes)) or type(value).__name__ == "bool_":
        raise ParameterError(f"{name} must be a number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise ParameterError(f"{name} must be finite, got {value!r}")
    return x


def positive(value, name: str) -> float:
    """Return ``value`` as a float, raising unless it is finite and > 0."""
    x = finite(value, name)
    if x <= 0:
        raise ParameterError(f"{name} must be > 0, got {value!r}")
    return x


def nonnegative(value, name: str) -> float:
    """Return ``value`` as a float, raising unless it is finite and >= 0."""
    x = finite(value, name)
    if x < 0:
        raise ParameterError(f"{name} must be >= 0, got {value!r}")
    return x


def positive_int(value, name: str) -> int:
    """Return ``value`` as an int, raising unless it is an integer >= 1."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) and not (
        isinstance(value, numbers.Real) and float(value).is_integer()
    ):
        raise ParameterError(f"{name} must be an integer >= 1, got {value!r}")
    if int(value) < 1:
        raise ParameterError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


def only_keys(data: Mapping, valid: Iterable[str], where: str) -> dict:
    """Check that the mapping ``data`` has only ``valid`` keys and return it as a dict."""
    reject_unknown(data.keys(), valid, where)
    return dict(data)


def is_ocp(problem) -> bool:
    """True if ``problem`` is a general :class:`hevoc.ocp.OCP`, without importing :mod:`hevoc.ocp`
    (a one-state solve never loads it: if that module is not loaded, no OCP exists)."""
    import sys

    module = sys.modules.get("hevoc.ocp.problem")
    return module is not None and isinstance(problem, module.OCP)
