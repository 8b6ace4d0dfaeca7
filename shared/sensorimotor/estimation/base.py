"""The interface every Jacobian estimator shares.

An estimator learns Â (m × n), the sensorimotor Jacobian of features y ∈ Rᵐ with respect
to the configuration x ∈ Rⁿ, from a stream of observations::

    est.observe(u, y)            # the robot moved by u since the last sample; y is read now

The first observation of a feature row only records y.  ``rows`` restricts an observation
to the features one sensor measured, so several sensors with their own rates feed one
estimator: each row keeps its own last y and the motion accumulated since then.
"""

from __future__ import annotations

import errno
import os
import stat
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import msgpack
import numpy as np

from sensorimotor import _validate as check
from sensorimotor import arrays

#: Names of the counters every estimator keeps.
COUNTERS = (
    *("recorded", "updates", "skipped", "rejected", "unreached", "inflations", "bounded"),
    "relocalised",
)


@dataclass(frozen=True)
class Update:
    """What one call of ``observe`` did.

    Attributes
    ----------
    status : str
        ``"recorded"`` (first sample of these rows: y stored, nothing learned),
        ``"updated"``, ``"skipped"`` (motion too small to carry information; the motion is
        kept and added to the next one), ``"rejected"`` (gated as an outlier) or
        ``"unreached"`` (a distributed network none of whose units the sample reaches).
    rows : ndarray of int, shape (k,)
        The feature rows this observation measured.
    innovation : ndarray, shape (k,) or None
        Prediction error before the update: δ − Â u, or y − ŷ when y is filtered.
    innovation_var : ndarray, shape (k,) or None
        Its predicted variance (Kalman estimators; rows are independent, so S is diagonal).
    nis : float or None
        Normalised innovation squared νᵀS⁻¹ν, χ²-distributed with k degrees of freedom.
    inflated : bool
        Whether this update inflated the covariance (sustained high NIS).
    """

    status: str
    rows: np.ndarray
    innovation: np.ndarray | None = None
    innovation_var: np.ndarray | None = None
    nis: float | None = None
    inflated: bool = False


@dataclass
class _Counters:
    values: dict[str, int] = field(default_factory=lambda: dict.fromkeys(COUNTERS, 0))

    def bump(self, name: str, by: int = 1) -> None:
        self.values[name] += by


class Estimator:
    """Base class: validation, per-row sample bookkeeping, counters, state round-trip.

    Subclasses implement ``_update`` and list their learned arrays in ``_ARRAYS``; their
    constructor keyword arguments, returned by ``_config``, rebuild them in ``from_state``.

    Every estimator also keeps an **excitation record**, E = Σ u uᵀ over the motions of
    the observations it learned from (or carried), so that a caller can tell which
    directions of x it has never seen at work: :meth:`excitation`.
    """

    kind: ClassVar[str] = "estimator"
    #: Attribute names of the arrays that ``state()`` saves and ``from_state()`` restores.
    _ARRAYS: ClassVar[tuple[str, ...]] = ("_y_last", "_y_known", "_pending", "_excitation")
    #: Arrays a snapshot from an older version may lack (they keep their initial value).
    _OPTIONAL_ARRAYS: ClassVar[frozenset[str]] = frozenset({"_excitation"})
    #: Capabilities, declared so that callers need not know the class:
    #: whether observations need the configuration x;
    needs_x: ClassVar[bool] = False
    #: whether it observes every feature row at once (a model of the whole vector y, or
    #: units that each hold a whole Jacobian), not the rows one sensor measured;
    whole_vector: ClassVar[bool] = False
    #: whether :meth:`inflate` widens the uncertainty of rows (a changed sensor);
    can_inflate: ClassVar[bool] = False
    #: whether it has units that an exploration places (``begin_exploration``/``place``).
    can_place: ClassVar[bool] = False

    def __init__(self, m: int, n: int):
        self.m = check.dimension("m", m)
        self.n = check.dimension("n", n)
        self._all_rows = np.arange(self.m)
        self._init_samples()

    def _init_samples(self) -> None:
        self._y_last = np.zeros(self.m)
        self._y_known = np.zeros(self.m, dtype=bool)
        # Motion since each row's last consumed sample (kept across skipped updates).
        self._pending = np.zeros((self.m, self.n))
        self._excitation = np.zeros((self.n, self.n))  # E = Σ u uᵀ
        self._counters = _Counters()

    # ----------------------------------------------------------------- interface
    @property
    def jacobian(self) -> np.ndarray:
        """The current estimate Â, shape (m, n) (read-only view)."""
        raise NotImplementedError

    def jacobian_at(self, x) -> np.ndarray:
        """The estimate at configuration x, shape (m, n); global estimators ignore x."""
        check.vector("x", x, self.n)
        return self.jacobian

    @property
    def counters(self) -> dict[str, int]:
        """Counts of recorded, updated, skipped and rejected observations, and inflations."""
        return dict(self._counters.values)

    def observe(self, u, y, x=None, rows=None, noise=None) -> Update:
        """Take one observation.

        Parameters
        ----------
        u : array_like, shape (n,)
            Motion of the robot since the previous observation of these rows.
        y : array_like, shape (k,)
            The features now, for ``rows`` (k = m when ``rows`` is None).
        x : array_like, shape (n,), optional
            The configuration now (required by position-dependent estimators).
        rows : sequence of int, optional
            The feature rows measured; None means all m.
        noise : float or array_like, shape (k,), optional
            Measurement variance of y for these rows (Kalman estimators).

        Returns
        -------
        Update
        """
        r = self._all_rows if rows is None else check.rows("rows", rows, self.m)
        u = check.vector("u", u, self.n)
        y = check.vector("y", y, r.size)
        if x is None:
            if self.needs_x:
                raise ValueError(
                    f"x: {type(self).__name__} needs the configuration, shape ({self.n},)"
                )
        else:
            x = check.vector("x", x, self.n)
        if noise is not None:
            noise = check.variances("noise", noise, r.size)

        known = self._y_known[r]
        if not known.all():
            new = ~known
            self._record(r[new], y[new], noise if noise is None else noise[new])
            self._counters.bump("recorded")
            if not known.any():
                return Update("recorded", r)
            r, y = r[known], y[known]
            noise = noise if noise is None else noise[known]
        upd = self._update(u, y, r, x, noise)
        if upd.status in ("updated", "skipped"):
            # learned from, or carried into the next: the motion was seen at work
            with np.errstate(over="ignore", invalid="ignore"):
                E = self._excitation + np.outer(u, u)
            if np.isfinite(E).all():
                self._excitation = E
        return upd

    def excitation(self) -> np.ndarray:
        """Per coordinate j, the motion seen along x_j that the other coordinates' motions
        do not explain: s_j = 1 / (E + εI)⁻¹_jj, in x's units squared (shape (n,)).

        s_j is E_jj for motions along the axes alone, and ~0 for a coordinate never moved
        or moved only in lockstep with others (whose separate effect is then unknown)."""
        E = self._excitation
        trace = float(np.trace(E))
        if not trace > 0.0:
            return np.zeros(self.n)
        eps = 1e-12 * trace
        try:
            inv = np.linalg.inv(E + eps * np.eye(self.n))
        except np.linalg.LinAlgError:
            return np.zeros(self.n)
        return 1.0 / np.maximum(np.diag(inv), 1e-300)

    def forget(self, rows=None) -> None:
        """Forget the last sample of ``rows`` (all by default), keeping what was learned:
        their next observation only records y.  For a sensor whose readings may be offset
        from the last one's (a new sensor, a recalibration), so that no difference spans
        the two."""
        r = self._all_rows if rows is None else check.rows("rows", rows, self.m)
        self._y_known[r] = False
        self._pending[r] = 0.0

    def inflate(self, rows=None) -> None:
        """Widen what is believed of ``rows`` so that a changed mapping is learned fast;
        only estimators with ``can_inflate`` do anything."""

    def report(self, x=None) -> dict[str, Any]:
        """Method-specific state for ``estimator/state`` (JSON-serialisable), at the
        configuration ``x`` where that matters; {} by default."""
        return {}

    def reset(self) -> None:
        """Forget everything learned and every sample: back to the constructor's state."""
        self.__init__(**self._config())

    def state(self) -> dict[str, Any]:
        """A plain dict (msgpack- and JSON-serialisable) that ``from_state`` restores."""
        return {
            "type": self.kind,
            "config": self._config(),
            "arrays": {
                name.lstrip("_"): arrays.encode(getattr(self, name)) for name in self._ARRAYS
            },
            "counters": self.counters,
        }

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> Estimator:
        """Rebuild an estimator from ``state()``; raises ValueError naming a bad field."""
        if not isinstance(state, dict):
            raise ValueError("state: expected a dict from Estimator.state()")
        if state.get("type") != cls.kind:
            raise ValueError(f"state.type: expected {cls.kind!r}, got {state.get('type')!r}")
        for key in ("config", "arrays", "counters"):
            if not isinstance(state.get(key), dict):
                raise ValueError(f"state.{key}: expected a dict")
        est = cls(**state["config"])
        for name in cls._ARRAYS:
            key = name.lstrip("_")
            if key not in state["arrays"]:
                if name in cls._OPTIONAL_ARRAYS:
                    continue
                raise ValueError(f"state.arrays.{key}: missing")
            current = getattr(est, name)
            value = arrays.decode(f"state.arrays.{key}", state["arrays"][key], current.shape)
            value = value.astype(current.dtype)
            if value.dtype.kind == "f" and not np.isfinite(value).all():
                raise ValueError(f"state.arrays.{key}: not finite")
            setattr(est, name, value)
        est._restored()
        for name in COUNTERS:
            est._counters.values[name] = int(state["counters"].get(name, 0))
        return est

    def save(self, path) -> None:
        """Write ``state()`` to ``path`` as msgpack, atomically (a crash leaves the old file)."""
        save_state(self.state(), path)

    @classmethod
    def load(cls, path) -> Estimator:
        """Read an estimator saved by :meth:`save`."""
        return cls.from_state(load_state(path))

    # ------------------------------------------------------------ for subclasses
    def _config(self) -> dict[str, Any]:
        raise NotImplementedError

    def _restored(self) -> None:
        """Hook run after ``from_state`` has set the arrays."""

    def _record(self, r: np.ndarray, y: np.ndarray, noise: np.ndarray | None) -> None:
        self._y_last[r] = y
        self._y_known[r] = True
        self._pending[r] = 0.0

    def _update(self, u, y, r, x, noise) -> Update:
        raise NotImplementedError

    def _secant(self, u: np.ndarray, y: np.ndarray, r: np.ndarray):
        """Per-row motion U (k, n) and feature change δ (k,) since each row's last sample."""
        U = self._pending[r] + u
        return U, y - self._y_last[r]

    def _consume(self, r: np.ndarray, y: np.ndarray, U: np.ndarray, used) -> None:
        """Rows in ``used`` start afresh from y; the others keep accumulating motion."""
        if used is True:
            self._y_last[r] = y
            self._pending[r] = 0.0
            return
        self._y_last[r[used]] = y[used]
        self._pending[r[used]] = 0.0
        self._pending[r[~used]] = U[~used]


def save_state(state: dict[str, Any], path) -> None:
    """Write a state dict as msgpack via a temporary file and an atomic rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(msgpack.packb(state, use_bin_type=True))
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


#: The largest snapshot read (the biggest network of units is a few MB).
MAX_SNAPSHOT = 64 << 20


def load_state(path, max_bytes: int = MAX_SNAPSHOT) -> dict[str, Any]:
    """Read a state dict written by :func:`save_state`; ValueError if it is not one.

    Only a regular file is read (opened non-blocking, so a FIFO or a device can neither
    block nor feed it), at most ``max_bytes`` of it; OSError when there is none."""
    # not through a link (O_NOFOLLOW): a name in the snapshot folder is a file there,
    # never one a link points to elsewhere
    try:
        fd = os.open(
            path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOFOLLOW", 0)
        )
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise ValueError(f"{path}: a symbolic link, not read") from None
        raise
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise ValueError(f"{path}: not a regular file")
        if info.st_size > max_bytes:
            raise ValueError(f"{path}: {info.st_size} bytes, more than the {max_bytes} read")
        with os.fdopen(fd, "rb", closefd=False) as f:
            data = f.read(max_bytes + 1)
    finally:
        os.close(fd)
    try:
        state = msgpack.unpackb(data, raw=False, strict_map_key=False)
    except Exception as exc:  # msgpack raises several unrelated types
        raise ValueError(f"{path}: not an estimator snapshot ({type(exc).__name__})") from exc
    if not isinstance(state, dict):
        raise ValueError(f"{path}: not an estimator snapshot")
    return state


def readonly(a: np.ndarray) -> np.ndarray:
    """A read-only view, so callers cannot corrupt an estimator's state in place."""
    v = a.view()
    v.flags.writeable = False
    return v
