"""Typed arrays as plain data: ``{"shape": [...], "data": [...]}``.

The one encoding of an ndarray in every message, snapshot and ``state()`` dict.  Two
forms of ``data`` are accepted everywhere:

- a flat list of floats: readable, and JSON-safe (snapshots, ``state()``, JSON replies);
- raw little-endian float64 bytes with ``"dtype": "<f8"``: what the hot message paths
  send, ~50x cheaper to encode than a list, and still exact.

Both round-trip bit-exactly.
"""

from __future__ import annotations

import math

import numpy as np

DTYPE = "<f8"


def encode(a, binary: bool = False) -> dict:
    """Encode an array as ``{"shape": [...], "data": [flat float list]}``, or with
    ``binary`` as ``{"shape": [...], "dtype": "<f8", "data": bytes}``."""
    a = np.asarray(a, dtype=float)
    if binary:
        # tobytes() copies in C order already; only a big-endian array needs converting.
        data = a.tobytes() if a.dtype.str == DTYPE else a.astype(DTYPE).tobytes()
        return {"shape": list(a.shape), "dtype": DTYPE, "data": data}
    return {"shape": list(a.shape), "data": a.ravel().tolist()}


def is_encoded(obj) -> bool:
    return (
        isinstance(obj, dict)
        and "shape" in obj
        and "data" in obj
        and set(obj) <= {"shape", "data", "dtype"}
    )


def decode(name: str, obj, shape: tuple[int | None, ...] | None = None) -> np.ndarray:
    """Decode and check an encoded array; ``None`` in ``shape`` accepts any size.

    Raises
    ------
    ValueError
        Naming ``name`` when the object is not an encoded array, its data does not fill
        its shape, it does not match ``shape``, or it holds NaN or Inf.
    """
    if not isinstance(obj, dict) or "shape" not in obj or "data" not in obj:
        raise ValueError(f"{name}: expected an array {{'shape': [...], 'data': [...]}}")
    dims = obj["shape"]
    if not isinstance(dims, list | tuple) or not all(
        isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in dims
    ):
        raise ValueError(f"{name}.shape: expected a list of non-negative integers, got {dims!r}")
    raw = obj["data"]
    if isinstance(raw, bytes | bytearray | memoryview):
        if obj.get("dtype") != DTYPE:
            raise ValueError(
                f"{name}.dtype: expected {DTYPE!r} with bytes data, got {obj.get('dtype')!r}"
            )
        if len(raw) % 8:
            raise ValueError(f"{name}.data: {len(raw)} bytes are not whole float64 values")
        data = np.frombuffer(bytes(raw), dtype=DTYPE).astype(float)
    else:
        try:
            data = np.asarray(raw, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name}.data: expected a list of numbers") from exc
    if data.ndim != 1 or data.size != math.prod(dims):  # (np.prod: 20 µs a call)
        raise ValueError(f"{name}: {data.size} values do not fill shape {list(dims)}")
    a = data.reshape(dims)
    if shape is not None and (
        len(shape) != a.ndim
        or any(s is not None and s != d for s, d in zip(shape, a.shape, strict=True))
    ):
        want = "(" + ", ".join("k" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: contains NaN or Inf")
    return a
