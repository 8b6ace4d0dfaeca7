"""Structure-based estimation: a model linear in its parameters, y = L(x) π.

With a known regressor L(x) (m × p), the parameters π̂ minimise, over a window of the
last K observations::

    U = γ/2 Σ_k ‖L(x_k) π̂ − y_k‖²,      ∂U/∂π̂ = γ Σ_k L(x_k)ᵀ (L(x_k) π̂ − y_k)

and the Jacobian follows from the structure, Â(x) = ∂/∂x (L(x) π̂).

Two solvers reach that minimum:

- ``lstsq`` (the default): the minimum itself, every observation.  Stacking the window,
  Φ = [L(x_1); …; L(x_K)] and Y, π̂ = argmin ‖Φπ − Y‖² + ρ‖C(π − π̂_prev)‖², solved by
  SVD on columns equilibrated by C = diag(‖Φ_j‖).  The ridge ρ = 1e-10 (relative, as
  the columns have unit norm) changes nothing a window excites, and keeps a parameter
  it does not (a coordinate that never moved: its column is constant, the offset's
  twin) at its last value instead of trading it against the offset.  On the
  ultrasound's Hooke model, L = [1, p_z] with p_z ∈ [0.09, 0.098] m has a condition
  number near 6e4: plain descent was 42% off after 300 noise-free samples, the
  minimum is exact.
- ``gradient``: the paper's form, ``iterations`` steps per observation, preconditioned
  by the diagonal D of the Hessian Σ LᵀL and normalised by the largest eigenvalue of
  D^-½ (Σ LᵀL) D^-½, which converges for 0 < rate < 2 whatever the scaling, but slowly
  where L is ill-conditioned.

A model built before any state is known (its offsets at zero) is seeded at its first
observation: each feature's offset makes L(x)π = y there.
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

    @property
    def offsets(self) -> np.ndarray:
        """Index in π of each feature's offset π_i0, shape (m,)."""
        return self._start.copy()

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

SOLVERS = ("lstsq", "gradient")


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
        Gradient steps per observation (``solver="gradient"``).
    n : int, optional
        Dimension of x, when the regressor does not say.
    solver : str
        ``lstsq`` (the minimum of U over the window) or ``gradient`` (descent on U).
    seed : bool
        Whether the first observation sets the offsets, so that L(x)π = y there (for a
        ``pi0`` whose offsets were not known); needs an ``AffineRegressor``.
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
        solver: str = "lstsq",
        seed: bool = False,
        min_excitation: float = 1e-9,
    ):
        if solver not in SOLVERS:
            raise ValueError(f"solver: expected one of {', '.join(SOLVERS)}, got {solver!r}")
        self.solver = solver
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
        self._win_x = np.zeros((self.window, self.n))
        self._win_len = np.zeros(2, dtype=np.intp)  # [count, next slot]
        self._x = np.zeros(self.n)
        self.seed = bool(seed)
        if self.seed and not hasattr(regressor, "offsets"):
            raise ValueError("seed: needs a regressor that names its offsets (AffineRegressor)")
        self.min_excitation = check.scalar("min_excitation", min_excitation, strict=True)
        # each column's scale: a slope's is the motion that determines it (see _solve)
        self._column_scale = self.min_excitation * np.ones(self.p)
        self._seeded = np.array([not self.seed])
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
        """π̂ by parameter name (the regressor's ``params`` when it names them)."""
        names = getattr(self.regressor, "params", [f"p{i}" for i in range(self.p)])
        return {"parameters": dict(zip(names, self._pi.tolist(), strict=True))}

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
        if not self._seeded[0]:
            # The offsets make L(x)π = y at the first observation: π_i0 += y_i − L_i(x)π
            self._pi[self.regressor.offsets] += y - np.asarray(self.regressor(x)) @ self._pi
            self._seeded[0] = True
        self._add(x, y)
        if self.solver == "lstsq":
            return self._solve(x, y, r)
        return self._descend(x, y, r)

    def _solve(self, x, y, r) -> Update:
        """π̂ = argmin ‖Φπ − Y‖² over the window, in the directions it determines.

        With an affine regressor, L(x) = L(0) + Σ_j x_j ∂L/∂x_j, so centring the window on
        its mean x̄ is the same model with the offsets moved: rows L(x_k) − L(x̄) + L(0).
        A direction is determined when the window moved along it by ``min_excitation`` at
        least (in task units, summed in quadrature over the window): the offsets' columns
        are scaled by their own norm √K, every slope's by ``min_excitation``, and the step
        Δ = π − π̂_prev is the least-squares one on the singular directions of at least 1;
        along the others π̂ keeps its value.  Below that much motion the features' noise,
        not the structure, would set the slope."""
        k = self._win_len[0]
        L = self._win_L[:k]
        e = y - L[(self._win_len[1] - 1) % self.window] @ self._pi
        if not hasattr(self.regressor, "offsets"):
            return self._solve_plain(L, self._win_y[:k], r, e)
        xbar = self._win_x[:k].mean(axis=0)
        shift = np.asarray(self.regressor(xbar)) - np.asarray(self.regressor(np.zeros(self.n)))
        Phi = (L - shift).reshape(k * self.m, self.p)
        theta0 = self._pi_centred(xbar)
        res = self._win_y[:k].reshape(k * self.m) - Phi @ theta0
        c = self._column_scale.copy()
        c[self.regressor.offsets] = np.sqrt(k)
        with np.errstate(over="ignore", invalid="ignore"):
            try:
                U, sv, Vt = np.linalg.svd(Phi / c, full_matrices=False)
            except np.linalg.LinAlgError:
                sv = np.array([np.nan])
        if not np.isfinite(sv).all() or sv[0] <= 0:
            self._counters.bump("skipped")
            return Update("skipped", r, innovation=e)
        keep = sv >= 1.0
        dz = Vt[keep].T @ ((U[:, keep].T @ res) / sv[keep])
        pi = self._uncentre(theta0 + dz / c, xbar)
        return self._accept(pi, r, e)

    def _solve_plain(self, L, Y, r, e) -> Update:
        """A structure that names no offsets (a plain callable): the minimum of U, columns
        equilibrated, directions numerically null (1e-9 of the largest) kept."""
        Phi = L.reshape(-1, self.p)
        res = Y.reshape(-1) - Phi @ self._pi
        c = np.linalg.norm(Phi, axis=0)
        c = np.maximum(c, 1e-12 * max(float(c.max()), 1e-300))
        with np.errstate(over="ignore", invalid="ignore"):
            dz = np.linalg.lstsq(Phi / c, res, rcond=1e-9)[0]
        pi = self._pi + dz / c
        return self._accept(pi, r, e)

    def _accept(self, pi: np.ndarray, r, e) -> Update:
        """Take the new π̂, or refuse a non-finite one (absurd inputs) and keep the old."""
        if not np.isfinite(pi).all():
            self._counters.bump("rejected")
            return Update("rejected", r, innovation=e)
        self._pi = pi
        self._counters.bump("updates")
        return Update("updated", r, innovation=e)

    def _pi_centred(self, xbar: np.ndarray) -> np.ndarray:
        """π in the window-centred model: each offset moved to y_i at x̄ (π_i0 + Σ π_ij x̄_j)."""
        theta = self._pi.copy()
        theta[self.regressor.offsets] = np.asarray(self.regressor(xbar)) @ self._pi
        return theta

    def _uncentre(self, theta: np.ndarray, xbar: np.ndarray) -> np.ndarray:
        """π of the plain model from θ of the centred one: π_i0 = θ_i0 − Σ θ_ij x̄_j."""
        pi = theta.copy()
        off = self.regressor.offsets
        slopes = theta.copy()
        slopes[off] = 0.0
        pi[off] = theta[off] - np.asarray(self.regressor(xbar)) @ slopes
        return pi

    def _add(self, x, y) -> None:
        count, slot = self._win_len
        self._win_L[slot] = self.regressor(x)
        self._win_y[slot] = y
        self._win_x[slot] = x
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
        return self._accept(pi, r, e)

    _ARRAYS = (
        *Estimator._ARRAYS,
        *("_pi", "_win_L", "_win_y", "_win_x", "_win_len", "_x", "_seeded"),
    )

    def _config(self) -> dict[str, Any]:
        spec = self.regressor.spec() if hasattr(self.regressor, "spec") else None
        return {
            "regressor": spec if spec is not None else self.regressor,
            "pi0": self._pi0.tolist(),
            "rate": self.rate,
            "window": self.window,
            "iterations": self.iterations,
            "n": self.n,
            "solver": self.solver,
            "seed": self.seed,
            "min_excitation": self.min_excitation,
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
