"""Argument checks shared by the pure algorithms.

Every check raises ``ValueError`` whose message starts with the argument's name and says
what was expected, e.g. ``"u: expected shape (4,), got (3,)"``.  The algorithms call these
on every public entry point, so that no estimator ever stores a NaN.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def vector(name: str, value, size: int | None = None) -> np.ndarray:
    """A finite float64 vector of ``size`` entries (any size when ``size`` is None)."""
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected a numeric vector, got {type(value).__name__}") from exc
    if v.ndim != 1 or (size is not None and v.shape[0] != size):
        want = f"({size},)" if size is not None else "(k,)"
        raise ValueError(f"{name}: expected shape {want}, got {v.shape}")
    if not np.isfinite(v).all():
        raise ValueError(f"{name}: contains NaN or Inf")
    return v


def matrix(name: str, value, shape: tuple[int | None, int | None]) -> np.ndarray:
    """A finite float64 matrix; a ``None`` in ``shape`` accepts any size on that axis."""
    try:
        M = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected a numeric matrix, got {type(value).__name__}") from exc
    ok = M.ndim == 2 and all(s is None or s == d for s, d in zip(shape, M.shape, strict=True))
    if not ok:
        want = "(" + ", ".join("k" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {M.shape}")
    if not np.isfinite(M).all():
        raise ValueError(f"{name}: contains NaN or Inf")
    return M


def scalar(name: str, value, *, minimum: float = 0.0, strict: bool = False) -> float:
    """A finite float ``>= minimum`` (``> minimum`` when ``strict``)."""
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected a number, got {type(value).__name__}") from exc
    if not math.isfinite(x):
        raise ValueError(f"{name}: expected a finite number, got {x}")
    if x < minimum or (strict and x == minimum):
        op = ">" if strict else ">="
        raise ValueError(f"{name}: expected a number {op} {minimum:g}, got {x:g}")
    return x


def positive(name: str, value, zero: bool = False) -> float:
    """A finite number > 0 (``zero``: >= 0), given as a number (not a bool, not a string):
    a setting's check, its message naming it."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating):
        raise ValueError(f"{name}: expected a number, got {value!r}")
    v = float(value)
    if not np.isfinite(v) or v < 0 or (v == 0 and not zero):
        raise ValueError(f"{name}: expected a number {'>= 0' if zero else '> 0'}, got {value!r}")
    return v


def count(name: str, value) -> int:
    """An integer >= 0 (a bool is not one)."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
        raise ValueError(f"{name}: expected an integer >= 0, got {value!r}")
    return int(value)


def dimension(name: str, value) -> int:
    """A positive integer size."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name}: expected a positive integer, got {value!r}")
    return int(value)


def rows(name: str, value, m: int) -> np.ndarray:
    """Distinct feature row indices in ``[0, m)``; ``None`` means every row."""
    if value is None:
        return np.arange(m)
    idx = np.asarray(value)
    if idx.ndim != 1 or idx.size == 0 or not np.issubdtype(idx.dtype, np.integer):
        raise ValueError(f"{name}: expected a non-empty sequence of integer row indices")
    if idx.min() < 0 or idx.max() >= m:
        raise ValueError(f"{name}: indices must lie in [0, {m}), got {idx.tolist()}")
    if np.unique(idx).size != idx.size:
        raise ValueError(f"{name}: indices must be distinct, got {idx.tolist()}")
    return idx.astype(np.intp)


def variances(name: str, value, size: int) -> np.ndarray:
    """Positive variances: a scalar broadcast to ``size`` entries, or one per entry."""
    v = np.asarray(value, dtype=float)
    if v.ndim == 0:
        v = np.full(size, float(v))
    v = vector(name, v, size)
    if (v <= 0).any():
        raise ValueError(f"{name}: variances must be > 0, got {v.tolist()}")
    return v


def covariance(name: str, value, n: int) -> np.ndarray:
    """A symmetric positive semi-definite n × n matrix; a scalar means ``value * I``."""
    C = np.asarray(value, dtype=float)
    if C.ndim == 0:
        scalar(name, C)
        return float(C) * np.eye(n)
    C = matrix(name, C, (n, n))
    if not np.allclose(C, C.T):
        raise ValueError(f"{name}: expected a symmetric matrix")
    if np.linalg.eigvalsh(C).min() < -1e-12 * max(1.0, np.abs(C).max()):
        raise ValueError(f"{name}: expected a positive semi-definite matrix")
    return 0.5 * (C + C.T)


def names(name: str, value, size: int) -> list[str]:
    """A list of ``size`` distinct strings."""
    if not isinstance(value, Sequence) or isinstance(value, str):
        raise ValueError(f"{name}: expected a list of {size} strings")
    out = [str(v) for v in value]
    if len(out) != size or len(set(out)) != size:
        raise ValueError(f"{name}: expected {size} distinct names, got {out}")
    return out
