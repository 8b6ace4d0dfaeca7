"""Kalman-Broyden: the Broyden update as a Kalman filter on the entries of Â.

State and model (rows of Â stacked, ``a = vec(Â)``, mn entries)::

    a_{t+1} = a_t + w,          w ~ N(0, Q),  Q = I_m ⊗ Q_n        (random walk)
    δ_t     = H a_t + v,        H = I_m ⊗ uᵀ,  v ~ N(0, R)

    K = P Hᵀ (H P Hᵀ + R)⁻¹,    a ← a + K (δ − H a),
    P ← (I − K H) P (I − K H)ᵀ + K R Kᵀ                                (Joseph form)

With P = pI, Q = 0 and R → 0 one update is exactly Broyden with Γ = 1; with R = rI it is
Broyden with the adaptive gain p‖u‖² / (p‖u‖² + r).

**Filtering the features** (``filter_features=True``, the default).  Differencing noisy
features, δ = y_{t+1} − y_t, doubles their noise and correlates consecutive δ.  Instead
each row's state is augmented with its feature, s_i = [y_i, a_iᵀ]ᵀ::

    s_i ← F s_i + w,   F = [[1, uᵀ], [0, I]]   (y_i ← y_i + a_iᵀ u)
    z_i = y_i + v,     h = e₀,  v ~ N(0, r_i)

so the filter sees every raw sample once, with its own variance.  The first sample of a
row sets y_i; with P0 = pI, Q = 0 and r → 0 the next update is again Broyden with Γ = 1.

**Second order** (``order=2``, with filtered features).  A random walk lets Â lag behind
a Jacobian that changes as the robot moves.  The local quadratic model adds each row's
Hessian H_i (its n(n+1)/2 distinct entries η_i) to the state::

    y_i ← y_i + a_iᵀu + ½ uᵀH_i u,     a_i ← a_i + H_i u,     η_i ← η_i + w

which is still linear in the state for a known u, so the same filter applies with a
larger F(u).  On the planar-arm camera map it cuts the Jacobian error by about 2.5×
(bench/estimators.py).

**The structured fast path.**  Rows never couple: Q, P0 and H are block diagonal per row.
Rows measured together, with the same noise, therefore keep one shared covariance Σ
(d × d, d = n or n + 1), P = blockdiag(Σ_{c(i)}); an update costs O(k d + d²) for k rows
instead of O((md)³).  :class:`KalmanBroydenReference` runs the same filter with the full
md state on ``filterpy.kalman.KalmanFilter``; the two agree on the same data.

**Bounded covariance.**  Without excitation along a direction of x, nothing is learned
there while the random walk adds Q every step, so the variance in that direction grows
without bound; the first small motion along it then gets a huge gain, and noise moves
Â.  After each prediction the Jacobian (and Hessian) block Σ_b of a row is therefore
kept within ``max_variance`` × its prior: in coordinates whitened by the prior's
standard deviations, W = D⁻¹ Σ_b D⁻¹ = V Λ Vᵀ, and when a variance exceeds the bound,

    T = D V diag(√min(1, β/λ_j)) Vᵀ D⁻¹,    Σ ← T̃ Σ T̃ᵀ,   T̃ = blockdiag(1, T)

a congruence (so Σ stays positive definite, and y's cross-covariance shrinks with its
block) that caps each eigenvalue of W at β and leaves the well-known directions alone.

**Consistency.**  The normalised innovation squared NIS = Σ_i ν_i² / S_i of a sample is
χ² with k degrees of freedom while the model fits.  A single spike beyond the
``gate_probability`` quantile is an outlier: it is rejected, and counted.  NIS above the
``inflate_probability`` quantile on ``inflate_after`` consecutive samples of the same rows
means the model changed (the sensor moved, the object changed): the rows' Jacobian
covariance is inflated by ``inflate_scale · P0`` and that sample is learned from.

**An untuned random walk** (no ``process_noise`` given) is scaled by the same test on
average (covariance matching, :meth:`KalmanBroyden._adapt`): the running mean of NIS/k
above 1 grows Q, below 1 shrinks it.  How fast a Jacobian changes per step is the
map's and the motion's, not the filter's to guess: on the planar arm's pixel map, in
closed loop with steps of ~0.2 rad, a fixed 1e-4·P0 lagged, and 40% of the samples
fell beyond the gate as outliers.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np

from sensorimotor import _validate as check
from sensorimotor.estimation.base import Estimator, Update, readonly
from sensorimotor.estimation.instantaneous import _initial


@lru_cache(maxsize=4096)
def chi2_quantile(probability: float, dof: int) -> float:
    """The ``probability`` quantile of χ² with ``dof`` degrees of freedom."""
    from scipy.stats import chi2  # scipy comes with filterpy; imported only when gating

    return float(chi2.ppf(probability, dof))


def _as_list(C: np.ndarray):
    return C.tolist() if C.ndim else float(C)


#: The default process noise, as a fraction of P0 (a random walk of 1% of the prior σ).
PROCESS_FRACTION = 1e-4


class KalmanBroyden(Estimator):
    """Kalman-filter variant of the Broyden update, with multi-sensor fusion.

    Parameters
    ----------
    m, n : int
        Number of features and of controls.
    process_noise : float or array_like, shape (n, n), optional
        Q_n, the random-walk covariance of one row of Â per update (a scalar q means qI);
        by default ``PROCESS_FRACTION`` × P0 (each entry wanders by 1% of its prior σ a
        step), scaled by the filter's consistency (``adapt_process_noise``).
    measurement_noise : float or array_like, shape (m,)
        Variance of one feature measurement y: one for all, or one per feature.  It must
        be declared: no default is right for both pixels and newtons, and a wrong one
        gates out good samples or trusts noise.
    A0 : array_like, shape (m, n), optional
        Initial estimate (zeros by default).
    P0 : float or array_like, shape (n, n), optional
        Initial covariance of one row of Â (a scalar p means pI); by default the mean
        square of A0's entries (each entry as uncertain as an entry is large).  From a
        zero A0 there is no scale to take, and it must be declared.
    filter_features : bool
        Filter y together with Â (see the module notes); False uses differenced features.
    order : {1, 2}
        1: Â follows a random walk; 2: the local quadratic model (needs filter_features).
    hessian_process_noise : float
        Random-walk variance of each Hessian entry per update (``order=2``).
    P0_hessian : float, optional
        Initial variance of each Hessian entry (``order=2``); by default the mean
        diagonal of P0.
    feature_process_noise : float
        Variance added to each y_i per update for what a linear model misses
        (``filter_features`` only).
    gate_probability : float
        χ² quantile beyond which one sample is rejected as an outlier; 1 disables gating.
    inflate_probability : float
        χ² quantile that, exceeded on ``inflate_after`` consecutive samples, inflates.
    inflate_after : int
        Consecutive high-NIS samples that trigger an inflation; 0 disables it.
    inflate_scale : float
        Inflation adds ``inflate_scale * P0`` to the rows' Jacobian covariance.
    max_variance : float
        Bound on each row's Jacobian (and Hessian) covariance, in units of its prior P0
        (see the module notes); 0 leaves it unbounded.
    adapt_process_noise : bool, optional
        Scale the random walk by the filter's own consistency (``_adapt``); by default
        when ``process_noise`` is not given.
    """

    kind = "kalman"
    can_inflate = True

    def __init__(
        self,
        m: int,
        n: int,
        process_noise=None,
        measurement_noise=None,
        A0=None,
        P0=None,
        filter_features: bool = True,
        feature_process_noise: float = 0.0,
        gate_probability: float = 0.9999,
        inflate_probability: float = 0.99,
        inflate_after: int = 3,
        inflate_scale: float = 1.0,
        order: int = 1,
        hessian_process_noise: float = 0.0,
        P0_hessian: float | None = None,
        max_variance: float = 10.0,
        adapt_process_noise: bool | None = None,
    ):
        super().__init__(m, n)
        if measurement_noise is None:
            raise ValueError(
                "measurement_noise: declare each feature's noise variance, in its units "
                "squared (e.g. 1.0 for σ = 1 px); the filter cannot guess it"
            )
        self._R = check.variances("measurement_noise", measurement_noise, self.m)
        self._A0 = _initial("A0", A0, self.m, self.n)
        if P0 is None:
            P0 = float(np.mean(self._A0 * self._A0))
            if not P0 > 0.0:
                raise ValueError(
                    "P0: A0 is zero, so there is no scale for the prior variance of Â's "
                    "entries; declare P0 (e.g. the square of a typical entry)"
                )
        self._P0n = check.covariance("P0", P0, self.n)
        # untuned, the random walk's scale is learned from the filter's own consistency
        self.adapt_process_noise = (
            process_noise is None if adapt_process_noise is None else bool(adapt_process_noise)
        )
        if process_noise is None:
            process_noise = PROCESS_FRACTION * self._P0n
        self._Qn = check.covariance("process_noise", process_noise, self.n)
        self.filter_features = bool(filter_features)
        self.feature_process_noise = check.scalar("feature_process_noise", feature_process_noise)
        self.gate_probability = check.scalar("gate_probability", gate_probability, strict=True)
        self.inflate_probability = check.scalar(
            "inflate_probability", inflate_probability, strict=True
        )
        for name in ("gate_probability", "inflate_probability"):
            if getattr(self, name) > 1.0:
                raise ValueError(f"{name}: expected a probability in (0, 1]")
        self.inflate_after = check.count("inflate_after", inflate_after)
        self.inflate_scale = check.scalar("inflate_scale", inflate_scale)

        if order not in (1, 2):
            raise ValueError(f"order: expected 1 or 2, got {order!r}")
        if order == 2 and not self.filter_features:
            raise ValueError("order: the second-order model needs filter_features=True")
        self.order = order
        self.hessian_process_noise = check.scalar("hessian_process_noise", hessian_process_noise)
        if P0_hessian is None:
            P0_hessian = float(np.trace(self._P0n)) / self.n
        self.P0_hessian = check.scalar("P0_hessian", P0_hessian)

        # Each row's state: [y_i, a_iᵀ, η_iᵀ]: y_i when filtering features, η_i (the
        # upper triangle of the row's Hessian) for the second-order model.
        self._off = 1 if self.filter_features else 0
        self._pairs = [(i, j) for i in range(self.n) for j in range(i, self.n)]
        nh = len(self._pairs) if order == 2 else 0
        self.d = self._off + self.n + nh
        self._a = slice(self._off, self._off + self.n)
        self._X = np.zeros((self.m, self.d))
        self._X[:, self._a] = self._A0
        # Per-row process noise Q̃ = blockdiag(q_y, Q_n, q_h I); prior blockdiag(0, P0, p_h I).
        self._Q = np.zeros((self.d, self.d))
        self._Q[self._a, self._a] = self._Qn
        self._P0 = np.zeros((self.d, self.d))
        self._P0[self._a, self._a] = self._P0n
        if nh:
            hh = slice(self._off + self.n, self.d)
            self._Q[hh, hh] = self.hessian_process_noise * np.eye(nh)
            self._P0[hh, hh] = self.P0_hessian * np.eye(nh)
        if self.filter_features:
            self._Q[0, 0] = self.feature_process_noise
        self._e0 = np.zeros(self.d)
        self._e0[0] = 1.0
        self._I = np.eye(self.d)
        self.max_variance = check.scalar("max_variance", max_variance)
        # The bounded block: every state but y whose prior variance is > 0.
        prior = np.diag(self._P0).copy()
        self._bounded = np.flatnonzero(prior > 0)
        self._bounded = self._bounded[self._bounded >= self._off]
        self._prior_sd = np.sqrt(prior[self._bounded])
        self._limit = self.max_variance * prior[self._bounded]
        self._q_scale = np.ones(1)  # Q̃'s multiplier (adapt_process_noise)
        self._nis_avg = np.ones(1)  # the running mean of NIS / k it follows
        self._init_filter()
        self._streak: dict[bytes, int] = {}
        self.last_update: Update | None = None
        # The χ² quantiles the gate and the inflation test need, now rather than at the
        # first update: the first one imports scipy.stats, 1–2.5 s on these machines, and
        # inside the estimator's loop that stalled the Jacobian stream just as the robot
        # first moved (the controller then held for a whole lockstep run).
        for k in range(1, min(self.m, 8) + 1):
            if self.inflate_after:
                chi2_quantile(self.inflate_probability, k)
            if self.gate_probability < 1.0:
                chi2_quantile(self.gate_probability, k)
            if self.adapt_process_noise:
                chi2_quantile(self.ADAPT_CLIP, k)

    # ------------------------------------------------------------------ public
    @property
    def jacobian(self) -> np.ndarray:
        return readonly(self._X[:, self._a])

    @property
    def hessians(self) -> np.ndarray:
        """Each feature's estimated Hessian ∂²y_i/∂x², shape (m, n, n) (``order=2``)."""
        if self.order != 2:
            raise AttributeError("hessians: only estimated with order=2")
        H = np.zeros((self.m, self.n, self.n))
        for k, (i, j) in enumerate(self._pairs):
            H[:, i, j] = H[:, j, i] = self._X[:, self._off + self.n + k]
        return H

    def transition(self, u) -> np.ndarray:
        """F(u), the per-row state transition for the motion u, shape (d, d)."""
        F = np.eye(self.d)
        if not self.filter_features:
            return F
        n, off = self.n, self._off
        # y ← y + aᵀu
        F[0, self._a] = u
        if self.order == 2:
            for k, (i, j) in enumerate(self._pairs):
                c = off + n + k
                # y ← y + ½ uᵀHu:  ½u_i² for a diagonal entry, u_i u_j off the diagonal
                F[0, c] = 0.5 * u[i] * u[i] if i == j else u[i] * u[j]
                # a ← a + H u
                F[off + i, c] += u[j]
                if i != j:
                    F[off + j, c] += u[i]
        return F

    @property
    def features(self) -> np.ndarray:
        """The filtered features ŷ, shape (m,) (``filter_features`` only)."""
        if not self.filter_features:
            raise AttributeError("features: only filtered with filter_features=True")
        return readonly(self._X[:, 0])

    @property
    def measurement_noise(self) -> np.ndarray:
        return readonly(self._R)

    def covariance(self, row: int) -> np.ndarray:
        """Covariance of row ``row``'s state, shape (d, d) ([y, a] or a)."""
        if not 0 <= row < self.m:
            raise ValueError(f"row: expected an index in [0, {self.m}), got {row}")
        return self._row_covariance()[row]

    def covariance_summary(self) -> list[dict[str, Any]]:
        """One entry per group of rows sharing a covariance: rows, trace and max variance
        of the Jacobian part."""
        C = self._row_covariance()
        groups: dict[bytes, list[int]] = {}
        for i in range(self.m):
            groups.setdefault(C[i].tobytes(), []).append(i)
        out = []
        for rows in groups.values():
            Ca = C[rows[0]][self._a, self._a]
            out.append(
                {
                    "rows": rows,
                    "trace": float(np.trace(Ca)),
                    "max_variance": float(np.diag(Ca).max()),
                }
            )
        return out

    def report(self, x=None) -> dict[str, Any]:
        return {
            "covariance": self.covariance_summary(),
            "process_noise_scale": float(self._q_scale[0]),
        }

    def inflate(self, rows=None, scale: float | None = None) -> None:
        """Add ``scale · P0`` to the Jacobian covariance of ``rows`` (all by default):
        what a calibration change or a new sensor calls for, so those rows re-learn fast."""
        r = self._all_rows if rows is None else check.rows("rows", rows, self.m)
        scale = self.inflate_scale if scale is None else check.scalar("scale", scale)
        self._add_covariance(r, scale * self._P0)
        self._counters.bump("inflations")

    # ---------------------------------------------------------- the filter step
    def _update(self, u, y, r, x, noise) -> Update:
        rv = self._R[r] if noise is None else noise
        if self.filter_features:
            z, Rz = y, rv
        else:
            # δ = y_{t+1} − y_t has twice the variance of one sample.
            z, Rz = y - self._y_last[r], 2.0 * rv
            self._y_last[r] = y
        nu, S = self._trial(u, z, r, Rz)
        # NIS = νᵀ S⁻¹ ν with S diagonal (rows are independent)
        nis = float(np.dot(nu, nu / S))
        k = r.size
        if self.adapt_process_noise and np.isfinite(nis):
            self._adapt(nis, k)
        key = r.tobytes()
        inflated = False
        if self.inflate_after and nis > chi2_quantile(self.inflate_probability, k):
            streak = self._streak.get(key, 0) + 1
            if streak >= self.inflate_after:
                # Sustained inconsistency: the model changed; re-open the covariance and
                # learn from this very sample.
                nu, S = self._inflate_trial(r, self.inflate_scale * self._P0)
                self._counters.bump("inflations")
                inflated, streak = True, 0
            self._streak[key] = streak
        else:
            self._streak[key] = 0
        if (
            not inflated
            and self.gate_probability < 1.0
            and nis > chi2_quantile(self.gate_probability, k)
        ):
            self._reject()
            self._counters.bump("rejected")
            self.last_update = Update("rejected", r, nu, S, nis)
            return self.last_update
        if not np.isfinite(nu).all() or not np.isfinite(S).all() or not self._accept():
            # Overflow (absurd inputs far outside the model's scale): keep the old state.
            self._parts = []
            self._counters.bump("rejected")
            self.last_update = Update("rejected", r, nu, S, nis)
            return self.last_update
        self._counters.bump("updates")
        self.last_update = Update("updated", r, nu, S, nis, inflated)
        return self.last_update

    #: adapt_process_noise: the running mean's rate, the multiplier's gain and range, and
    #: the χ² quantile each sample's NIS is clipped at.
    ADAPT_RATE, ADAPT_GAIN, ADAPT_RANGE, ADAPT_CLIP = 0.05, 0.1, (1e-3, 1e4), 0.9999

    def _adapt(self, nis: float, k: int) -> None:
        """Covariance matching for an untuned random walk: NIS/k has mean 1 while the
        filter is consistent, so its running mean ν̄ drives the multiplier s of Q̃::

            ν̄ ← ν̄ + β (min(NIS, χ²_k(``ADAPT_CLIP``)) / k − ν̄),    s ← s · exp(κ (ν̄ − 1))

        within ``ADAPT_RANGE`` (the clip keeps one outlier from opening it).  A Jacobian
        that changes as the robot moves (large steps across a curved map) makes the
        innovations larger than P predicts, and s grows until Â keeps up; a well-fitted
        one lets s shrink, and the estimate averages the noise.  For the next
        prediction (this one is made)."""
        ratio = min(nis, chi2_quantile(self.ADAPT_CLIP, k)) / k
        self._nis_avg[0] += self.ADAPT_RATE * (ratio - self._nis_avg[0])
        lo, hi = self.ADAPT_RANGE
        self._q_scale[0] = float(
            np.clip(self._q_scale[0] * np.exp(self.ADAPT_GAIN * (self._nis_avg[0] - 1.0)), lo, hi)
        )

    # ---------------------------------------------- structured numerical core
    # A bank of shared covariances: row i's state covariance is self._cov[self._row_cov[i]].
    def _init_filter(self) -> None:
        self._cov: dict[int, np.ndarray] = {0: self._P0.copy()}
        self._refs: dict[int, int] = {0: self.m}
        self._row_cov = np.zeros(self.m, dtype=np.intp)
        self._next_id = 1

    def _partitions(self, r: np.ndarray, rv: np.ndarray):
        """Split rows r into groups that share a covariance id and a noise variance."""
        ids = self._row_cov[r]
        if (ids == ids[0]).all() and (rv == rv[0]).all():
            return [(int(ids[0]), float(rv[0]), slice(None))]
        groups: dict[tuple[int, float], list[int]] = {}
        for j, key in enumerate(zip(ids.tolist(), rv.tolist(), strict=True)):
            groups.setdefault(key, []).append(j)
        return [(cid, v, np.array(js)) for (cid, v), js in groups.items()]

    def _store(self, r: np.ndarray, C: np.ndarray, old: int) -> None:
        """Move rows r, which all had covariance id ``old``, to a new shared covariance C."""
        cid = self._next_id
        self._next_id += 1
        self._cov[cid] = C
        self._refs[cid] = r.size
        self._row_cov[r] = cid
        self._refs[old] -= r.size
        if self._refs[old] == 0:
            del self._cov[old], self._refs[old]

    def _record(self, r, y, noise) -> None:
        super()._record(r, y, noise)
        if not self.filter_features:
            return
        rv = self._R[r] if noise is None else noise
        self._X[r, 0] = y
        for cid, v, js in self._partitions(r, rv):
            # The first sample fixes y_i: variance r_i, no correlation with a_i yet.
            C = self._cov[cid].copy()
            C[0, :] = 0.0
            C[:, 0] = 0.0
            C[0, 0] = v
            self._store(r[js], C, cid)

    def _trial(self, u, z, r, Rz):
        """Predict, and form innovation ν (k,) and its variance S (k,); commit later."""
        parts = []
        nu = np.empty(r.size)
        S = np.empty(r.size)
        F = self.transition(u)
        # The measurement row: y itself, or δ = aᵀu when differencing.
        h = self._e0 if self.filter_features else u
        for cid, v, js in self._partitions(r, Rz):
            rows = r[js]
            Xr = self._X[rows]
            if self.filter_features:
                # s⁻ = F s   (ŷ⁻ = ŷ + âᵀu [+ ½uᵀĤu],  â⁻ = â [+ Ĥu])
                Xr = Xr @ F.T
                # Σ⁻ = F Σ Fᵀ + Q̃
                C = F @ self._cov[cid] @ F.T + self._q_scale[0] * self._Q
            else:
                # a⁻ = a,  Σ⁻ = Σ + Q
                C = self._cov[cid] + self._q_scale[0] * self._Q
            bounded = self.bound(C)
            if bounded is not C:
                C = bounded
                self._counters.bump("bounded", rows.size)
            # ν = z − hᵀs⁻,  S = hᵀΣ⁻h + r
            nu[js] = nu_p = z[js] - Xr @ h
            S[js] = float(h @ C @ h) + v
            parts.append([rows, js, Xr, C, nu_p, v, h, cid])
        self._parts = parts
        return nu, S

    def bound(self, C: np.ndarray) -> np.ndarray:
        """C (d × d, one row's state covariance) with its Jacobian and Hessian block kept
        within ``max_variance`` × P0 (module notes: T̃ Σ T̃ᵀ); C itself when it is."""
        b = self._bounded
        if not self.max_variance or not b.size or (C[b, b] <= self._limit).all():
            return C
        sd = self._prior_sd
        lam, V = np.linalg.eigh(C[np.ix_(b, b)] / np.outer(sd, sd))
        shrink = np.sqrt(np.minimum(1.0, self.max_variance / np.maximum(lam, 1e-300)))
        T = self._I.copy()
        T[np.ix_(b, b)] = (sd[:, None] * (V * shrink) @ V.T) / sd[None, :]
        C = T @ C @ T.T
        return 0.5 * (C + C.T)

    def _inflate_trial(self, r, D):
        """Add D to the predicted covariances of the trial and recompute S."""
        S = np.empty(r.size)
        nu = np.empty(r.size)
        for part in self._parts:
            _rows, js, _Xr, C, nu_p, v, h, _cid = part
            part[3] = C = C + D
            nu[js] = nu_p
            S[js] = float(h @ C @ h) + v
        return nu, S

    def _reject(self) -> None:
        # The robot did move: keep the prediction, drop the measurement.
        for rows, _js, Xr, C, _nu, _v, _h, cid in self._parts:
            self._X[rows] = Xr
            self._store(rows, C, cid)
        self._parts = []

    def _accept(self) -> bool:
        """Commit the trial's measurement update; False (and no change) if not finite."""
        new = []
        for rows, _js, Xr, C, nu_p, v, h, cid in self._parts:
            Ch = C @ h
            # K = Σ⁻h / (hᵀΣ⁻h + r)
            K = Ch / (float(h @ Ch) + v)
            # s ← s⁻ + K ν
            Xr += np.outer(nu_p, K)
            # Σ ← (I − K hᵀ) Σ⁻ (I − K hᵀ)ᵀ + r K Kᵀ      (Joseph form)
            IKH = self._I - np.outer(K, h)
            C = IKH @ C @ IKH.T + v * np.outer(K, K)
            if not (np.isfinite(Xr).all() and np.isfinite(C).all()):
                return False
            new.append((rows, Xr, 0.5 * (C + C.T), cid))
        for rows, Xr, C, cid in new:
            self._X[rows] = Xr
            self._store(rows, C, cid)
        self._parts = []
        return True

    def _add_covariance(self, r, D) -> None:
        for cid, _v, js in self._partitions(r, np.zeros(r.size)):
            self._store(r[js], self._cov[cid] + D, cid)

    # ------------------------------------------------------------ persistence
    def _row_covariance(self) -> np.ndarray:
        return np.stack([self._cov[int(c)] for c in self._row_cov])

    def _set_row_covariance(self, C: np.ndarray) -> None:
        self._init_filter()
        seen: dict[bytes, list[int]] = {}
        for i in range(self.m):
            seen.setdefault(C[i].tobytes(), []).append(i)
        for rows in seen.values():
            self._store(np.array(rows), C[rows[0]].copy(), 0)

    row_covariance = property(_row_covariance, _set_row_covariance)
    _ARRAYS = (*Estimator._ARRAYS, "_X", "row_covariance", "_q_scale", "_nis_avg")
    #: (a snapshot from before the adaptive random walk has neither: it starts at 1)
    _OPTIONAL_ARRAYS = Estimator._OPTIONAL_ARRAYS | {"_q_scale", "_nis_avg"}

    def _config(self) -> dict[str, Any]:
        return {
            "m": self.m,
            "n": self.n,
            "process_noise": _as_list(self._Qn),
            "measurement_noise": self._R.tolist(),
            "A0": self._A0.tolist(),
            "P0": _as_list(self._P0n),
            "filter_features": self.filter_features,
            "feature_process_noise": self.feature_process_noise,
            "gate_probability": self.gate_probability,
            "inflate_probability": self.inflate_probability,
            "inflate_after": self.inflate_after,
            "inflate_scale": self.inflate_scale,
            "order": self.order,
            "hessian_process_noise": self.hessian_process_noise,
            "P0_hessian": self.P0_hessian,
            "max_variance": self.max_variance,
            "adapt_process_noise": self.adapt_process_noise,
        }


class KalmanBroydenReference(KalmanBroyden):
    """The same filter with the full md state on ``filterpy.kalman.KalmanFilter``.

    A reference for :class:`KalmanBroyden`: identical parameters, gating and inflation,
    but every step builds the full F (md × md), Q, H (k × md) and R and lets filterpy do
    the predict and the (Joseph-form) update.  It costs O((md)³) a step: for testing and
    benchmarking the structured fast path, not for running a robot.
    """

    kind = "kalman_reference"

    def _init_filter(self) -> None:
        from filterpy.kalman import KalmanFilter

        md = self.m * self.d
        self._kf = KalmanFilter(dim_x=md, dim_z=self.m)
        self._kf.x = self._X.reshape(md, 1).copy()
        # P = I_m ⊗ P̃0
        self._kf.P = np.kron(np.eye(self.m), self._P0)
        self._prior = None

    def _block(self, i: int) -> slice:
        return slice(i * self.d, (i + 1) * self.d)

    def _sync(self) -> None:
        self._X[:] = self._kf.x.reshape(self.m, self.d)

    def _record(self, r, y, noise) -> None:
        Estimator._record(self, r, y, noise)
        if not self.filter_features:
            return
        rv = self._R[r] if noise is None else noise
        x, P = self._kf.x, self._kf.P
        for i, yi, vi in zip(r.tolist(), y, rv, strict=True):
            j = i * self.d
            x[j, 0] = yi
            P[j, :] = 0.0
            P[:, j] = 0.0
            P[j, j] = vi
        self._sync()

    def _trial(self, u, z, r, Rz):
        md = self.m * self.d
        F = np.eye(md)
        Q = np.zeros((md, md))
        H = np.zeros((r.size, md))
        h = self._e0 if self.filter_features else u
        Fu = self.transition(u)
        for j, i in enumerate(r.tolist()):
            b = self._block(i)
            F[b, b] = Fu
            Q[b, b] = self._q_scale[0] * self._Q
            H[j, b] = h
        self._kf.predict(F=F, Q=Q)
        for i in r.tolist():
            b = self._block(i)
            C = self._kf.P[b, b]
            bounded = self.bound(C)
            if bounded is not C:
                self._kf.P[b, b] = bounded
                self._counters.bump("bounded")
        self._prior = (self._kf.x.copy(), self._kf.P.copy())
        self._trial_args = (z.reshape(-1, 1), np.diag(Rz), H)
        return self._filterpy_update()

    def _filterpy_update(self):
        self._kf.update(*self._trial_args)
        S = np.diag(self._kf.S).copy()
        return self._kf.y.ravel().copy(), S

    def _inflate_trial(self, r, D):
        x, P = self._prior
        P = P.copy()
        for i in r.tolist():
            b = self._block(i)
            P[b, b] += D
        self._prior = (x, P)
        self._kf.x, self._kf.P = x.copy(), P.copy()
        return self._filterpy_update()

    def _reject(self) -> None:
        self._kf.x, self._kf.P = self._prior
        self._sync()

    def _accept(self) -> bool:
        if not (np.isfinite(self._kf.x).all() and np.isfinite(self._kf.P).all()):
            self._kf.x, self._kf.P = self._prior
            return False
        self._sync()
        return True

    def _add_covariance(self, r, D) -> None:
        for i in r.tolist():
            b = self._block(i)
            self._kf.P[b, b] += D

    def _row_covariance(self) -> np.ndarray:
        return np.stack([self._kf.P[self._block(i), self._block(i)] for i in range(self.m)])

    def _set_row_covariance(self, C: np.ndarray) -> None:
        self._kf.P = np.zeros_like(self._kf.P)
        for i in range(self.m):
            self._kf.P[self._block(i), self._block(i)] = C[i]

    def _restored(self) -> None:
        self._kf.x = self._X.reshape(-1, 1).copy()

    row_covariance = property(_row_covariance, _set_row_covariance)
    _ARRAYS = KalmanBroyden._ARRAYS
