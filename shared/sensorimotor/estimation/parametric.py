"""Structure-based estimation: a model linear in its parameters, y = L(x) π.

With a known regressor L(x) (m × p), the parameters π̂ minimise, over a window of the
last K observations::

    U = γ/2 Σ_k ‖L(x_k) π̂ − y_k‖²,      ∂U/∂π̂ = γ Σ_k L(x_k)ᵀ (L(x_k) π̂ − y_k)

and the Jacobian follows from the structure, Â(x) = ∂/∂x (L(x) π̂).

Plain gradient descent on U stalls when the columns of L have very different scales
(a force in newtons next to an image location in pixels).  The step is therefore
preconditioned by the diagonal D of the Hessian Σ LᵀL and normalised by the largest
eigenvalue of D^-½ (Σ LᵀL) D^-½, which converges for 0 < rate < 2 whatever the scaling.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from sensorimotor import _validate as check
from sensorimotor.estimation.base import Estimator, Update


class AffineRegressor:
    """Each feature affine in a chosen subset of x: y_i = π_i0 + Σ_{j ∈ S_i} π_ij x_j.

    Parameters
    ----------
    n : int
        Dimension of x.
    inputs : sequence of sequences of int
        S_i for each feature i: the entries of x that feature depends on.
    features : sequence of str, optional
        Feature names.

    Attributes
    ----------
    m, n, p : int
        Features, configuration dimension, parameters.
    params : list of str
        Parameter names, ``"<feature>.1"`` for the offset and ``"<feature>.x<j>"``.
    """

    name = "affine"

    def __init__(self, n: int, inputs: Sequence[Sequence[int]], features=None):
        self.n = check.dimension("n", n)
        self.inputs = [sorted(int(j) for j in s) for s in inputs]
        for i, s in enumerate(self.inputs):
            if any(j < 0 or j >= self.n for j in s):
                raise ValueError(f"inputs[{i}]: indices must lie in [0, {self.n}), got {s}")
        self.m = check.dimension("inputs", len(self.inputs))
        self.features = check.names(
            "features", features or [f"y{i}" for i in range(self.m)], self.m
        )
        self.params = [
            p
            for f, s in zip(self.features, self.inputs, strict=True)
            for p in [f"{f}.1", *(f"{f}.x{j}" for j in s)]
        ]
        self.p = len(self.params)
        # Column offset of each feature's block of parameters.
        self._start = np.cumsum([0] + [1 + len(s) for s in self.inputs])[:-1]
        self._J = np.zeros((self.m, self.p, self.n))
        for i, s in enumerate(self.inputs):
            for k, j in enumerate(s):
                self._J[i, self._start[i] + 1 + k, j] = 1.0

    def __call__(self, x) -> np.ndarray:
        """L(x), shape (m, p)."""
        x = check.vector("x", x, self.n)
        L = np.zeros((self.m, self.p))
        for i, s in enumerate(self.inputs):
            c = self._start[i]
            L[i, c] = 1.0
            L[i, c + 1 : c + 1 + len(s)] = x[s]
        return L

    def jacobian(self, x) -> np.ndarray:
        """∂L/∂x, shape (m, p, n) (constant: the model is affine in x)."""
        check.vector("x", x, self.n)
        return self._J.copy()

    def spec(self) -> dict[str, Any]:
        return {"name": self.name, "n": self.n, "inputs": self.inputs, "features": self.features}


REGRESSORS: dict[str, Callable[..., AffineRegressor]] = {"affine": AffineRegressor}


def regressor_from_spec(spec: dict[str, Any]) -> AffineRegressor:
    """Rebuild a regressor from its ``spec()``.  (A scene's structured regressor is an
    affine one with its own inputs per feature: older snapshots that named it after the
    scene rebuild the same way, from those inputs.)"""
    if not isinstance(spec, dict) or not isinstance(spec.get("name"), str):
        raise ValueError(f"regressor: expected a spec naming one of {sorted(REGRESSORS)}")
    kwargs = {k: v for k, v in spec.items() if k != "name"}
    make = REGRESSORS.get(spec["name"])
    if make is None:
        if not {"n", "inputs"} <= set(kwargs):
            raise ValueError(f"regressor: expected a spec naming one of {sorted(REGRESSORS)}")
        make = AffineRegressor
    return make(**kwargs)


class Parametric(Estimator):
    """Gradient descent on U over a window; Â(x) = ∂/∂x (L(x) π̂).

    Parameters
    ----------
    regressor : callable or str or dict
        x (n,) ↦ L(x) (m, p); a :class:`AffineRegressor`, a registered name
        (``"affine"``) or its spec (a scene's: ``Scene.regressor``).  A plain callable needs ``n``.
    pi0 : array_like, shape (p,)
        Initial parameters.
    rate : float
        Normalised step, 0 < rate < 2.
    regressor_jacobian : callable, optional
        x ↦ ∂L/∂x (m, p, n).  Defaults to the regressor's ``jacobian`` method, if it has
        one, else central finite differences.
    window : int
        Number of recent observations in U.
    iterations : int
        Gradient steps per observation.
    n : int, optional
        Dimension of x, when the regressor does not say.
    """

    kind = "parametric"
    needs_x = True
    whole_vector = True

    def __init__(
        self,
        regressor,
        pi0,
        rate: float = 1.0,
        regressor_jacobian: Callable | None = None,
        window: int = 50,
        iterations: int = 5,
        n: int | None = None,
    ):
        if isinstance(regressor, str):
            regressor = regressor_from_spec({"name": regressor})
        elif isinstance(regressor, dict):
            regressor = regressor_from_spec(regressor)
        if not callable(regressor):
            raise ValueError("regressor: expected a callable x -> L(x), a name or a spec")
        n = getattr(regressor, "n", n)
        if n is None:
            raise ValueError("n: required when the regressor does not carry its dimension")
        n = check.dimension("n", n)
        L = np.asarray(regressor(np.zeros(n)), dtype=float)
        if L.ndim != 2:
            raise ValueError(f"regressor: expected L(x) of shape (m, p), got {L.shape}")
        super().__init__(L.shape[0], n)
        self.p = L.shape[1]
        self.regressor = regressor
        if regressor_jacobian is None:
            regressor_jacobian = getattr(regressor, "jacobian", None)
        self.regressor_jacobian = regressor_jacobian
        self._pi0 = check.vector("pi0", pi0, self.p).copy()
        self._pi = self._pi0.copy()
        self.rate = check.scalar("rate", rate, strict=True)
        if self.rate >= 2.0:
            raise ValueError(f"rate: expected 0 < rate < 2, got {self.rate:g}")
        self.window = check.dimension("window", window)
        self.iterations = check.dimension("iterations", iterations)
        self._win_L = np.zeros((self.window, self.m, self.p))
        self._win_y = np.zeros((self.window, self.m))
        self._win_len = np.zeros(2, dtype=np.intp)  # [count, next slot]
        self._x = np.zeros(self.n)
        # y = L(x)π needs no differences: every observation, the first too, is data.
        self._y_known[:] = True

    def forget(self, rows=None) -> None:
        """Nothing to forget: y = L(x)π needs no differences (see ``observe``)."""

    @property
    def parameters(self) -> np.ndarray:
        """π̂, shape (p,)."""
        return self._pi.copy()

    @property
    def jacobian(self) -> np.ndarray:
        """Â at the last observed configuration."""
        return self.jacobian_at(self._x)

    def predict(self, x) -> np.ndarray:
        """ŷ = L(x) π̂, shape (m,)."""
        return np.asarray(self.regressor(check.vector("x", x, self.n))) @ self._pi

    def report(self, x=None) -> dict[str, Any]:
        return {"parameters": self.parameters.tolist()}

    def jacobian_at(self, x) -> np.ndarray:
        x = check.vector("x", x, self.n)
        if self.regressor_jacobian is not None:
            # Â = Σ_k π̂_k ∂L_{·k}/∂x
            return np.einsum("ipn,p->in", np.asarray(self.regressor_jacobian(x)), self._pi)
        A = np.empty((self.m, self.n))
        for j in range(self.n):
            h = 1e-6 * max(1.0, abs(x[j]))
            e = np.zeros(self.n)
            e[j] = h
            A[:, j] = (self.predict(x + e) - self.predict(x - e)) / (2 * h)
        return A

    def observe(self, u, y, x=None, rows=None, noise=None) -> Update:
        if rows is not None:
            raise ValueError("rows: Parametric fits whole feature vectors; pass rows=None")
        return super().observe(u, y, x, rows, noise)

    def _update(self, u, y, r, x, noise) -> Update:
        self._add(x, y)
        return self._descend(x, y, r)

    def _add(self, x, y) -> None:
        count, slot = self._win_len
        self._win_L[slot] = self.regressor(x)
        self._win_y[slot] = y
        self._win_len[:] = min(count + 1, self.window), (slot + 1) % self.window
        self._x = x

    def _descend(self, x, y, r) -> Update:
        k = self._win_len[0]
        L, Y = self._win_L[:k], self._win_y[:k]
        e = y - L[(self._win_len[1] - 1) % self.window] @ self._pi
        # Hessian of U:  Σ_k L_kᵀ L_k  (p × p)
        Hm = np.einsum("kip,kiq->pq", L, L)
        # A parameter the window has not excited (its column of L is ~0, e.g. a
        # coordinate that never left zero) must not get a gain of 1/0: floor the
        # preconditioner at 1e-12 of the largest diagonal, so that it stays put.
        h = np.diag(Hm)
        d = np.sqrt(np.maximum(h, 1e-12 * max(float(h.max()), 1e-300)))
        Hs = Hm / np.outer(d, d)
        lam = float(np.linalg.eigvalsh(Hs)[-1])
        if lam <= 0.0:
            self._counters.bump("skipped")
            return Update("skipped", r, innovation=e)
        pi = self._pi.copy()
        with np.errstate(over="ignore", invalid="ignore"):
            for _ in range(self.iterations):
                # ∂U/∂π = Σ_k L_kᵀ (L_k π − y_k)
                g = np.einsum("kip,ki->p", L, np.einsum("kip,p->ki", L, pi) - Y)
                # π ← π − (rate/λ_max) D⁻¹ ∂U/∂π        (Jacobi-preconditioned)
                pi -= (self.rate / lam) * g / (d * d)
        if not np.isfinite(pi).all():
            self._counters.bump("rejected")
            return Update("rejected", r, innovation=e)
        self._pi = pi
        self._counters.bump("updates")
        return Update("updated", r, innovation=e)

    _ARRAYS = (*Estimator._ARRAYS, "_pi", "_win_L", "_win_y", "_win_len", "_x")

    def _config(self) -> dict[str, Any]:
        spec = self.regressor.spec() if hasattr(self.regressor, "spec") else None
        return {
            "regressor": spec if spec is not None else self.regressor,
            "pi0": self._pi0.tolist(),
            "rate": self.rate,
            "window": self.window,
            "iterations": self.iterations,
            "n": self.n,
            "regressor_jacobian": None if spec is not None else self.regressor_jacobian,
        }

    def state(self) -> dict[str, Any]:
        if not hasattr(self.regressor, "spec"):
            raise ValueError(
                "regressor: a plain callable cannot be saved; use AffineRegressor "
                "or a registered name"
            )
        s = super().state()
        del s["config"]["regressor_jacobian"]
        return s
