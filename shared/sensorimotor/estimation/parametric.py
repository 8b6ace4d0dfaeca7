"""Structure-based estimation: a model linear in its parameters, y = L(x) π.

With a known regressor L(x) (m × p), the parameters π̂ minimise, over a window of the
last K observations::

    U = γ/2 Σ_k ‖L(x_k) π̂ − y_k‖²,      ∂U/∂π̂ = γ Σ_k L(x_k)ᵀ (L(x_k) π̂ − y_k)

and the Jacobian follows from the structure, Â(x) = ∂/∂x (L(x) π̂).

Three solvers reach that minimum:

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

- ``rls``: recursive least squares, the minimum of U over everything seen, each
  observation weighted by its declared noise, as a Kalman filter on π with a random
  walk per observation (exactly the minimum with none): ``process_noise`` · P0 on the
  slopes, and ``offset_drift`` (0.1) of the observation's own variance on each offset,
  which follows slow drifts within a few observations.  (An offset's walk of
  ``process_noise`` · P0, 0.2 N a step on the ultrasound's force, where the sensor's
  noise is 0.05 N, made each secant 4× noisier than its samples: the stiffness's sd
  came out at 5% where the data gave 1.7%.)  Where a window forgets the probes that
  resolved two coordinates once they slide out of it, and is left with a servo's
  approach that moves them in lockstep (the ultrasound probe presses in as it tilts),
  this keeps their information.  A feature whose innovation exceeds ``gate`` σ (the
  world changed: a stiffer tissue, a moved sensor) has its block of the covariance
  inflated by its P0 (its offset again at the next observation, since the one that saw
  the change was mid-way through it), and is re-learned from what follows.  The filter runs on the
  parameters centred at the last configuration seen (each offset the feature's value
  there), where the plain affine columns (p_z ≈ 0.096 m beside the offset's 1) would
  make P nearly singular; and a slope learns only from motion of its coordinate.  A
  slope is local: where the robot comes to rest away from where a coordinate last
  moved alone, its slopes re-open and the controller probes it there
  (``_relocalise``).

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
    """Each feature affine in a chosen subset of x, and optionally in the magnitude of
    others: y_i = π_i0 + Σ_{j ∈ S_i} π_ij x_j + Σ_{j ∈ F_i} π_i|j| |x_j|.

    Linear in π either way, so every solver applies.  A folded input |x_j| models a
    feature even in x_j about 0 that grows whichever way x_j goes: a flat probe's
    corner pressing into tissue as it tilts either way (``UltrasoundScene.regressor``).

    Parameters
    ----------
    n : int
        Dimension of x.
    inputs : sequence of sequences of int
        S_i for each feature i: the entries of x that feature depends on.
    features : sequence of str, optional
        Feature names.
    folded : sequence of sequences of int, optional
        F_i for each feature i: the entries of x it depends on through |x_j|.

    Attributes
    ----------
    m, n, p : int
        Features, configuration dimension, parameters.
    params : list of str
        Parameter names: ``"<feature>.1"`` for the offset, ``"<feature>.x<j>"`` and
        ``"<feature>.|x<j>|"``.
    """

    name = "affine"

    def __init__(self, n: int, inputs: Sequence[Sequence[int]], features=None, folded=None):
        self.n = check.dimension("n", n)
        self.inputs = [sorted(int(j) for j in s) for s in inputs]
        self.m = check.dimension("inputs", len(self.inputs))
        self.folded = (
            [[] for _ in self.inputs]
            if folded is None
            else [sorted(int(j) for j in s) for s in folded]
        )
        if len(self.folded) != self.m:
            raise ValueError(
                f"folded: expected {self.m} lists (one per feature), got {len(self.folded)}"
            )
        for what, sets in (("inputs", self.inputs), ("folded", self.folded)):
            for i, s in enumerate(sets):
                if any(j < 0 or j >= self.n for j in s):
                    raise ValueError(f"{what}[{i}]: indices must lie in [0, {self.n}), got {s}")
        self.features = check.names(
            "features", features or [f"y{i}" for i in range(self.m)], self.m
        )
        self.params = [
            p
            for f, s, a in zip(self.features, self.inputs, self.folded, strict=True)
            for p in [f"{f}.1", *(f"{f}.x{j}" for j in s), *(f"{f}.|x{j}|" for j in a)]
        ]
        self.p = len(self.params)
        # Column offset of each feature's block of parameters.
        sizes = [1 + len(s) + len(a) for s, a in zip(self.inputs, self.folded, strict=True)]
        self._start = np.cumsum([0, *sizes])[:-1]
        # The structure per parameter: its feature, its input j (-1 for the offset), and
        # whether it multiplies |x_j|.
        self.param_feature = np.repeat(np.arange(self.m), sizes)
        self.param_input = np.array(
            [j for s, a in zip(self.inputs, self.folded, strict=True) for j in (-1, *s, *a)],
            dtype=np.intp,
        )
        self.param_folded = np.array(
            [
                f
                for s, a in zip(self.inputs, self.folded, strict=True)
                for f in [False] * (1 + len(s)) + [True] * len(a)
            ],
            dtype=bool,
        )
        self._J = np.zeros((self.m, self.p, self.n))
        plain = np.flatnonzero((self.param_input >= 0) & ~self.param_folded)
        self._J[self.param_feature[plain], plain, self.param_input[plain]] = 1.0

    @property
    def offsets(self) -> np.ndarray:
        """Index in π of each feature's offset π_i0, shape (m,)."""
        return self._start.copy()

    def __call__(self, x) -> np.ndarray:
        """L(x), shape (m, p)."""
        x = check.vector("x", x, self.n)
        j = self.param_input
        v = np.where(j < 0, 1.0, x[np.maximum(j, 0)])  # 1, x_j, or |x_j| per parameter
        L = np.zeros((self.m, self.p))
        L[self.param_feature, np.arange(self.p)] = np.where(self.param_folded, np.abs(v), v)
        return L

    def jacobian(self, x) -> np.ndarray:
        """∂L/∂x, shape (m, p, n): constant in the affine inputs, sign(x_j) in the folded
        ones (0 at x_j = 0, the mean of the two sides)."""
        x = check.vector("x", x, self.n)
        J = self._J.copy()
        c = np.flatnonzero(self.param_folded)
        J[self.param_feature[c], c, self.param_input[c]] = np.sign(x[self.param_input[c]])
        return J

    def inputs_of(self, features) -> np.ndarray:
        """The coordinates the parameters of ``features`` (indices, or a mask of m) depend
        on, sorted, shape (k,)."""
        mine = np.zeros(self.m, dtype=bool)
        mine[features] = True
        return np.unique(self.param_input[mine[self.param_feature] & (self.param_input >= 0)])

    def spec(self) -> dict[str, Any]:
        out = {"name": self.name, "n": self.n, "inputs": self.inputs, "features": self.features}
        if any(self.folded):
            out["folded"] = self.folded
        return out


REGRESSORS: dict[str, Callable[..., AffineRegressor]] = {"affine": AffineRegressor}

SOLVERS = ("lstsq", "gradient", "rls")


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
        ``lstsq`` (the minimum of U over the window), ``gradient`` (descent on U) or
        ``rls`` (the minimum over all observations, recursively; module notes).
    measurement_noise : float or array_like, shape (m,)
        ``rls``: each feature's variance, where an observation does not give its own.
    x_scale : array_like, shape (n,), optional
        ``rls``: a typical range of each coordinate (a workspace box's widths): P0 gives
        each slope a standard deviation of 100 feature units over that range, each
        offset 1000, and ``min_motion`` is a fraction of it.  Without it every slope's
        is 1000 too and every observation teaches every slope (no motion is "at rest"
        with no scale to say so).
    process_noise : float
        ``rls``: the random walk of each slope per observation, as a fraction of P0 (of
        every parameter, for a plain callable regressor).
    offset_drift : float
        ``rls``: the random walk of each offset (the feature's value at the last
        configuration) per observation, as a fraction of that observation's variance.
    gate : float
        ``rls``: innovations beyond this many σ inflate their feature's covariance.
    min_motion : float
        ``rls``: a slope learns from an observation only when its coordinate moved by
        this fraction of ``x_scale`` since the last one (``_recursive``).
    relocate : float
        ``rls`` with ``x_scale``: where the robot comes to rest farther than this
        fraction of a coordinate's range from where that coordinate last moved alone,
        its slopes are re-opened and it counts as unexcited again (``_relocalise``); 0
        never.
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
        measurement_noise=1.0,
        x_scale=None,
        process_noise: float = 1e-8,
        offset_drift: float = 0.1,
        gate: float = 6.0,
        min_motion: float = 0.005,
        relocate: float = 0.05,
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
        self._L0 = L  # L(0): the centred models shift by L(c) − L(0)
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
        self.measurement_noise = check.variances("measurement_noise", measurement_noise, self.m)
        self.x_scale = None if x_scale is None else check.vector("x_scale", x_scale, self.n)
        if self.x_scale is not None and not (self.x_scale > 0).all():
            raise ValueError(f"x_scale: expected positive ranges, got {self.x_scale.tolist()}")
        self.process_noise = check.scalar("process_noise", process_noise)
        self.offset_drift = check.scalar("offset_drift", offset_drift)
        self.gate = check.scalar("gate", gate, strict=True)
        self.min_motion = check.scalar("min_motion", min_motion)
        self.relocate = check.scalar("relocate", relocate)
        self._P0 = self._prior_covariance()
        self._P = np.diag(self._P0)
        self._x_ref = np.zeros(self.n)
        self._x_ref_set = np.array([False])
        self._reopen = np.zeros(self.m, dtype=bool)  # features whose offsets reopen next
        # where each coordinate last moved alone (its slopes taught there), and for how
        # many observations running the robot has been at rest (``_relocalise``)
        self._taught = np.zeros((self.n, self.n))
        self._taught_set = np.zeros(self.n, dtype=bool)
        self._rest = np.zeros(1, dtype=np.intp)
        self._rest_at = np.zeros(self.n)
        # the coordinates the structure names (fixed with the regressor)
        self._named = np.zeros(self.n, dtype=bool)
        if hasattr(regressor, "inputs_of"):
            self._named[regressor.inputs_of(np.arange(self.m))] = True

    def _prior_covariance(self) -> np.ndarray:
        """P0's diagonal: each offset's variance 1000², each slope's (100 / its input's
        range)², for an affine regressor with ``x_scale``; 1000² everywhere else."""
        P0 = np.full(self.p, 1e6)
        if hasattr(self.regressor, "param_input") and self.x_scale is not None:
            slopes = self.regressor.param_input >= 0
            P0[slopes] = (100.0 / self.x_scale[self.regressor.param_input[slopes]]) ** 2
        return P0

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

    def parameter_covariance(self) -> np.ndarray | None:
        """Cov(π̂), shape (p, p), from the ``rls`` filter; None for the other solvers,
        which keep no covariance.

        The filter's P is that of θ, the parameters centred at x_ref (module notes), and
        π = U θ with U linear (``_uncentre``: π_i0 = θ_i0 − Σ_c L_ic(x_ref) θ_c), so
        Cov(π̂) = U P Uᵀ.  A slope is the same in both, so its variance is P's own; an
        offset of the plain model carries its slopes' uncertainty times the lever
        arm L(x_ref).
        """
        if self.solver != "rls":
            return None
        P = self._P
        if getattr(self.regressor, "offsets", None) is not None and self._x_ref_set[0]:
            L_ref = np.asarray(self.regressor(self._x_ref), dtype=float)
            U = np.stack([self._uncentre(e, L_ref) for e in np.eye(self.p)], axis=1)
            P = U @ P @ U.T
        return 0.5 * (P + P.T)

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
        if self.solver == "rls":
            return self._recursive(x, y, r, noise)
        self._add(x, y)
        if self.solver == "lstsq":
            return self._solve(x, y, r)
        return self._descend(x, y, r)

    def _recursive(self, x, y, r, noise) -> Update:
        """One step of the Kalman filter on θ, π centred at x_ref (module notes)::

        P ← P + q·diag(P0)                 (random walk)
        e = y − H θ,  S = H P Hᵀ + R,      H = L(x) − (L(x_ref) − L(0))
        e_i² > gate² S_ii:  P_ii-block += diag(P0_i-block), S again
        K = P Hᵀ S⁻¹,  θ ← θ + K e,  P ← (I − KH) P (I − KH)ᵀ + K R Kᵀ   (Joseph)

        on the parameters ``a`` that may learn (a slope of a coordinate at rest is held,
        its cross-covariance carried: a Schmidt update); then centred on x, P ← T P Tᵀ.
        """
        offsets = getattr(self.regressor, "offsets", None)  # (None: a plain callable)
        if offsets is not None and not self._x_ref_set[0]:
            self._x_ref[:] = x
            self._x_ref_set[0] = True
        L = np.asarray(self.regressor(x), dtype=float)
        e = y - L @ self._pi
        if offsets is None:
            H, theta = L, self._pi.copy()
        else:
            L_ref = np.asarray(self.regressor(self._x_ref), dtype=float)
            H, theta = L - (L_ref - self._L0), self._pi_centred(L_ref)
        R = np.diag(self.measurement_noise if noise is None else noise)
        q = self.process_noise * self._P0
        if offsets is not None:
            # an offset (a feature's value here) drifts by a fraction of its own noise
            q = q.copy()
            q[offsets] = self.offset_drift * np.diag(R)
        P = self._P + np.diag(q)
        # Slopes learn only from a coordinate that moved by min_motion of its range since
        # the last observation.  A servo at rest jitters by its reaction to the features'
        # noise, and a regression on that jitter is biased (closed-loop identification:
        # the ultrasound's stiffness crept 16% up in 1200 converged steps); at rest an
        # observation tells the offsets.
        a = np.ones(self.p, dtype=bool)
        if offsets is not None and self.x_scale is not None:
            still = np.abs(x - self._x_ref) < self.min_motion * self.x_scale
            a &= ~(np.abs(self.regressor.jacobian(x)).sum(axis=0)[:, still].sum(axis=1) > 0)
        if (
            offsets is not None
            and self.x_scale is not None
            and self.relocate > 0.0
            and hasattr(self.regressor, "inputs_of")
        ):
            self._relocalise(x, ~still, P)
        if offsets is not None and self._reopen.any():
            # the observation that saw the change was mid-way through it (a tissue
            # re-settling, a sensor moving): its features' values are not anchors
            P[offsets[self._reopen], offsets[self._reopen]] += self._P0[offsets[self._reopen]]
            self._reopen[:] = False
        Ha, Paa = H[:, a], P[np.ix_(a, a)]
        S = Ha @ Paa @ Ha.T + R
        far = e**2 > self.gate**2 * np.diag(S)
        self._reopen[:] = far
        if far.any():
            # the world changed under these features: their parameters are uncertain
            # again, and the coordinates they depend on unexcited (the controller probes
            # them: Fusion.unknown_columns), which tells their slopes apart.  (A plain
            # callable says nothing of its structure: all of them.)
            if offsets is None:
                cols, coords = np.arange(self.p), np.arange(self.n)
            else:
                cols = np.flatnonzero(far[self.regressor.param_feature])
                coords = self.regressor.inputs_of(far)
            P[cols, cols] += self._P0[cols]
            Paa = P[np.ix_(a, a)]
            S = Ha @ Paa @ Ha.T + R
            self._counters.bump("inflations")
            self._excitation[coords, :] = 0.0
            self._excitation[:, coords] = 0.0
        with np.errstate(over="ignore", invalid="ignore"):
            try:
                K = np.linalg.solve(S, Ha @ Paa).T
            except np.linalg.LinAlgError:
                self._counters.bump("skipped")
                return Update("skipped", r, innovation=e)
            theta[a] = theta[a] + K @ e
            IKH = np.eye(int(a.sum())) - K @ Ha
            P[np.ix_(a, a)] = IKH @ Paa @ IKH.T + K @ R @ K.T
            P[np.ix_(a, ~a)] = IKH @ P[np.ix_(a, ~a)]
            P[np.ix_(~a, a)] = P[np.ix_(a, ~a)].T
        if not (np.isfinite(theta).all() and np.isfinite(P).all()):
            self._counters.bump("rejected")
            return Update("rejected", r, innovation=e)
        if offsets is None:
            self._P = 0.5 * (P + P.T)
            return self._accept(theta, r, e)
        pi = self._uncentre(theta, L_ref)
        # Centre on x for the next observation: each offset becomes the feature's value
        # here, θ_i0' = θ_i0 + Σ_c (L_ic(x) − L_ic(x_ref)) θ_c, so P' = T P Tᵀ.  (An
        # observation at rest then tells the value here, and the next one's motion from
        # here the slopes: not an offset extrapolated to x_ref by stale slopes.)
        D = L - L_ref
        D[:, offsets] = 0.0
        T = np.eye(self.p)
        T[offsets] += D
        P = T @ P @ T.T
        self._P = 0.5 * (P + P.T)
        self._x_ref[:] = x
        return self._accept(pi, r, e)

    #: Observations without motion after which the robot counts as at rest.
    REST_OBSERVATIONS = 5

    def _relocalise(self, x: np.ndarray, moved: np.ndarray, P: np.ndarray) -> None:
        """A slope holds near where it was taught.  The structure is the physics to first
        order only: on the ultrasound the contact's compliance, in series with the
        tissue's, changes with the face's tilt, so −∂φ/∂p_z at the servo's pose (2818 N/m)
        is not the one probed at home (2872).  Where the robot comes to rest
        (``REST_OBSERVATIONS`` observations without motion) farther than ``relocate`` of
        a coordinate's range from where that coordinate last moved alone, its slopes are
        re-opened (their variance += P0) and it counts as unexcited, so the controller
        probes it here (``Fusion.unknown_columns``), and the physical parameters it stands
        for are those of this pose.  (In the predicted covariance ``P``, in place.)"""
        named = self._named
        moving = moved & named
        if moving.sum() == 1:
            j = int(np.flatnonzero(moving)[0])
            self._taught[j] = x
            self._taught_set[j] = True
        # at rest: within min_motion of where the rest began (a servo creeping by less
        # than min_motion a step is not at rest)
        if (np.abs(x - self._rest_at) >= self.min_motion * self.x_scale)[named].any():
            self._rest_at[:] = x
            self._rest[0] = 0
        else:
            self._rest[0] += 1
        if self._rest[0] < self.REST_OBSERVATIONS:
            return
        away = np.abs(x - self._taught) / self.x_scale > self.relocate  # (n, n)
        far = np.flatnonzero(named & self._taught_set & away.any(axis=1))
        if not far.size:
            return
        cols = np.flatnonzero(np.isin(self.regressor.param_input, far))
        P[cols, cols] += self._P0[cols]
        self._excitation[far, :] = 0.0
        self._excitation[:, far] = 0.0
        self._taught_set[far] = False
        self._counters.bump("relocalised", int(far.size))  # (coordinates, not events)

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
        # centred on the window's mean row L̄ (L(x̄) for the affine inputs; a folded
        # |x_j|'s mean is not |x̄_j|, and an uncentred column would mix with the offset's)
        Lbar = L.mean(axis=0)
        shift = Lbar - self._L0
        Phi = (L - shift).reshape(k * self.m, self.p)
        theta0 = self._pi_centred(Lbar)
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
        pi = self._uncentre(theta0 + dz / c, Lbar)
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

    def _pi_centred(self, Lc) -> np.ndarray:
        """π in the model centred on the regressor row ``Lc`` (L at a configuration, or
        a window's mean): each offset becomes y_i there, π_i0 + Σ_c Lc_ic π_c."""
        theta = self._pi.copy()
        theta[self.regressor.offsets] = np.asarray(Lc) @ self._pi
        return theta

    def _uncentre(self, theta: np.ndarray, Lc) -> np.ndarray:
        """π of the plain model from θ of the one centred on ``Lc``: π_i0 = θ_i0 − Σ_c Lc_ic θ_c."""
        pi = theta.copy()
        off = self.regressor.offsets
        slopes = theta.copy()
        slopes[off] = 0.0
        pi[off] = theta[off] - np.asarray(Lc) @ slopes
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
        *("_P", "_x_ref", "_x_ref_set", "_reopen", "_taught", "_taught_set", "_rest", "_rest_at"),
    )
    #: (a snapshot from before the recursive solver has none: it starts from P0)
    _OPTIONAL_ARRAYS = Estimator._OPTIONAL_ARRAYS | {
        *("_P", "_x_ref", "_x_ref_set", "_reopen", "_taught", "_taught_set", "_rest", "_rest_at")
    }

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
            "measurement_noise": self.measurement_noise.tolist(),
            "x_scale": None if self.x_scale is None else self.x_scale.tolist(),
            "process_noise": self.process_noise,
            "offset_drift": self.offset_drift,
            "gate": self.gate,
            "min_motion": self.min_motion,
            "relocate": self.relocate,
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
