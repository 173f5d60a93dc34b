"""The mass estimator: gated 10 Hz regression rows in, ``Estimate`` out (paper IV-D/E, V).

Rows (design.md, eq. 11–15): ``A = [g·cos α, a_CAN, ρ/2·A_f·v²]``, ``B = F − m_rot·dv/dt``,
``X = [m·f_r, m, c_x]``; the mass is ``X[1]``. Column 0 is exact (mixed LS–TLS), the other columns
and ``B`` carry the (filtered) noise stds ``noise_std`` (4 values, one per column of ``[A B]``);
the solver adds an online equation-error estimate to ``B`` (``adapt_output``, see
:func:`canmass.core.tls.solve_from_r`) because unmodelled forces, not sensor noise, dominate.

Extra columns (beyond the paper) follow the model's 3: the wind model's two
(:meth:`MassEstimator._choose_model`), the force of one N·m of torque signal (exact; its
coefficient is the torque signal's offset, with a prior, and the reported mass averages the
models with and without it: :meth:`MassEstimator._with_prior`,
:meth:`MassEstimator._average_torque`) and the overrun force at unit efficiency
(``overrun_column``, exact; :func:`canmass.core.regress.overrun_force`). B carries the overrun
force with 1/η; the overrun column's coefficient ``d = 1/η − k`` is 0 when the car's overrun
efficiency k is 1/η, ``1/η − η`` when it is a constant η, anything for an ECU drag-torque model
that is off. The estimator fits ``d`` alongside and uses one of the three models (OVERRUN_MODELS,
:meth:`MassEstimator._choose_overrun`): the two conventions keep all the mass information of the
overrun rows, the fitted ``d`` costs some of it. While the fitted ``d`` cannot yet tell the two
conventions apart, the reported mass and std average them by their evidence
(:meth:`MassEstimator._average_overrun`, :func:`overrun_weight`).

The noise stds start as given (the config's ``noise_std`` through the filter) and are replaced by
the ones ``noise_source`` reports (the pipeline measures the sensors online,
:mod:`canmass.core.noise`) at the time of each batch's last row, when a column changes by more
than ``NOISE_UPDATE_REL``; the solver's factor is rescaled exactly (:meth:`IncrementalTLS.rescale`),
so every row keeps counting. A sensor three times noisier than configured otherwise leaves TLS
correcting a ninth of the attenuation, which is LS's bias.
Per batch of ``batch_s·rows_hz`` rows (the paper's buffer, IV-E; batches are cut by row count):

1. outlier treatment (eq. 16–19, robust band; :mod:`canmass.core.outliers`) with a batch fit;
2. excitation test (eq. 20, scale-free: :func:`canmass.core.outliers.relative_excitation`,
   threshold ``excitation_max``, default ``DEFAULT_EXCITATION_MAX``); a batch that fails is kept
   and more rows are buffered (the paper's "more data is buffered"), up to
   ``MAX_BUFFER_BATCHES`` batches, after which the oldest rows slide out;
3. load-change test (:meth:`MassEstimator._load_test`) of the batches since a standstill
   (:meth:`MassEstimator.note_stop`), up to ``LOAD_ARM_BATCHES`` of them, or, disarmed, of the
   last ``LOAD_WINDOW``; only once there is a mass to change from
   (:meth:`MassEstimator._load_testable`);
4. a second, *running* band against the converged solution (:meth:`MassEstimator._feed_banded`);
5. the incremental update (eq. 5–10) of the solver. Each row enters the solver at most once, so
   the running solution equals batch TLS on all accepted rows (the paper's overlapping sliding
   window is not used: it would count rows twice).

Uncertainty (``mass_std_kg``). The rows come from a 1 Hz low-pass sampled at 10 Hz, so neighbouring
rows are strongly correlated, and the residual is dominated by unmodelled forces (gusts, cornering,
grade error) rather than by sensor noise. The classical TLS covariance (white rows, residual-based
σ) is therefore several times too small. This module uses a *batch-means sandwich* (cluster-robust
covariance with the batches as clusters, Bartlett kernel weights in *time* between batches, i.e.
Newey–West on batch scores, and the cluster-jackknife leverage correction)::

    cov = (AᵀA − C)⁻¹ · Ŝ · (AᵀA − C)⁻¹ · (K − 1)/K · (t_ν(0.977)/2)²,   ν = K − p
    Ŝ = Σ_k ũ_k ũ_kᵀ + Σ_{j<k} (1 − |t_k − t_j|/b)₊ · (u_k u_jᵀ + u_j u_kᵀ)
    u_k = Σ_{i∈k} a_i(b_i − a_iᵀx) + n_k·h,   ũ_k = (I − M_k·(AᵀA − C)⁻¹)⁻¹·u_k

where ``C`` is the TLS noise correction of the normal equations, ``h = C·x/N`` the per-row share
of it (so that Σ u_k = 0), ``M_k`` the batch's ``AᵀA``, K the (effective) number of batches,
p = 3, ``t_k`` the batch's mean row time and b = ``COV_BANDWIDTH_S``. Correlation shorter than a
batch (5 s ≫ the filter's ~0.3 s) is summed inside ``u_k``; the kernel covers correlation reaching
into later batches. It is weighted by *time*, not by batch index: a gust or a head-wind stretch
does not end because the gate excluded a shift or a braking in between (the Bartlett function is
positive definite on the real line, so Ŝ stays positive semidefinite at irregular batch times).
The leverage correction matters while few strongly excited batches dominate; the Student factor
widens a std estimated from few batches so that ±2σ keeps its coverage.

Forces that vary more slowly than any fixed bandwidth (the along-road wind component changing
with the heading, a long grade error) make whole stretches of the drive err the same way; a kernel
estimate with a bandwidth near the data span is biased low (the centred scores sum to zero:
b = 120 s / 240 s gave 86.6 % / 81.3 % coverage on the accuracy benchmark, 30 s 88.6 %). A second,
*fixed-b* estimate therefore splits the accepted batches into G … 2G consecutive groups of equal
batch count (G = ``GROUPS``; groups merge pairwise as the drive grows, so their length stays a
fixed share of it) and uses the group scores as clusters with the ``t_{G'−1}`` factor — the
batch-means estimator whose coverage holds however long the correlation, as long as it is short
against a group. The reported covariance is the one of the two with the larger mass variance
(never below the classical one); the load-change test uses the kernel estimate (it compares a
30 s window with the running solution, a time scale the kernel covers). The group estimate is
not used with forgetting < 1 (its weights would need the groups' ages). All of it is kept in
bounded memory for the *current* x (``u_k`` is linear in ``[1, x, h]``; :class:`ScoreStats`).
Why not a per-batch autocorrelation estimate: it needs a model of how residual and regressor
correlations combine (the product, not either one), and 50 correlated rows estimate an
autocorrelation poorly; batch means need neither. VALID additionally needs ``VALID_MIN_BATCHES``
batches, because VALID is chosen when the estimated std is small, and with few batches that
selects the estimates whose std is underestimated.

Statuses produced: NO_DATA (no solution yet), CONVERGING, VALID (``mass_std/mass <=
valid_rel_std`` after ``max(min_updates, VALID_MIN_BATCHES)`` batches; left again only above
``VALID_HYSTERESIS`` times the threshold), LOAD_CHANGE (a jump was detected; until VALID again),
OUT_OF_RANGE (the solution left ``mass_min_kg..mass_max_kg``; the mass is clamped). STALE and FAULT
are set by the pipeline and the daemon. State changes happen in :meth:`update` only;
:meth:`estimate` is a read that never raises.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from scipy.special import stdtrit

from canmass.config import Config, EstimatorSettings
from canmass.core.outliers import MAD_TO_SIGMA, outlier_treatment, relative_excitation
from canmass.core.regress import (
    A_CAN_COLUMN,
    N_MODEL_COLUMNS,
    extra_channels,
    overrun_column,
    torque_offset_column,
)
from canmass.core.rls import RecursiveLS
from canmass.core.tls import IncrementalTLS, tls_solve
from canmass.core.types import REVISIONS, Estimate, Status

__all__ = [
    "DEFAULT_EXCITATION_MAX",
    "DEFAULT_NOISE_STD",
    "EXACT_COLUMNS",
    "MASS_INDEX",
    "MassEstimator",
    "RlsMassEstimator",
    "ScoreStats",
    "default_noise_std",
    "make_estimator",
]

N_INPUTS = N_MODEL_COLUMNS  #: the paper's columns of A (eq. 13); extra ones follow
MASS_INDEX = A_CAN_COLUMN  #: m multiplies a_CAN (eq. 13)
DRAG_INDEX = 2  #: c_x
EXACT_COLUMNS = (0,)
STATE_VERSION = 3
#: Measured noise stds replace the current ones only when a column changes by more than this.
NOISE_UPDATE_REL = 0.05

#: Excitation threshold (eq. 20, scale-free): largest relative mass std a batch alone may give.
DEFAULT_EXCITATION_MAX = 0.25
#: The buffer grows up to this many batches while the excitation test fails, then slides.
MAX_BUFFER_BATCHES = 6
#: A batch whose outlier band keeps fewer than this fraction of its rows is rejected.
MIN_KEPT_FRACTION = 0.5
#: VALID needs at least this many accepted batches (effective count with forgetting): the
#: batch-means covariance of fewer is too noisy, and VALID would select its low outliers.
VALID_MIN_BATCHES = 15
#: VALID is left only when the relative std exceeds this multiple of ``valid_rel_std``.
VALID_HYSTERESIS = 1.5
#: Load change: the mass offset of the last LOAD_WINDOW accepted batches (tested from
#: LOAD_WINDOW_MIN on) against the running solution, above LOAD_Z sigmas ...
LOAD_WINDOW = 6
LOAD_WINDOW_MIN = 4
LOAD_Z = 4.0
#: ... and at least this fraction of the running mass, on LOAD_PERSIST consecutive batches,
LOAD_MIN_REL = 0.03
LOAD_PERSIST = 3
#: ... also after dropping the LOAD_TRIM window batches that pull the offset most.
LOAD_TRIM = 2
LOAD_Z_TRIM = 3.0
#: Running band (second outlier stage) half-width in robust sigmas of the running residual.
RUN_BAND_SIGMA = 3.0
#: This many consecutive batches rejected by the running band restart the solver (LOAD_CHANGE,
#: once there is a mass to change from, like the window test);
#: without a standstill since the last restart ``RUN_REJECT_RESTART_MOVING`` are needed.
RUN_REJECT_RESTART = 6
RUN_REJECT_RESTART_MOVING = 24
#: A load can only change while the vehicle stands (doors, tailgate, hitch): the window test
#: is armed for this many accepted batches after a standstill (:meth:`MassEstimator.note_stop`),
#: after a restore and at the start; while driving, a stretch of wind or a long curve shows as
#: a 3 % offset of a 30 s window often enough to cost a false restart on low-dynamics drives.
#: Disarmed, a change (a stop the gate missed) needs ``LOAD_PERSIST_MOVING`` consecutive
#: candidate batches instead of ``LOAD_PERSIST``. Armed, the test's window holds the batches
#: since the stop (up to this many): the change point is known, and on cruising (highway)
#: LOAD_WINDOW batches carry too little excitation to show +300 kg at LOAD_Z; and its
#: reference std is the one at the stop (the new load's batches it lets through inflate the
#: running std and hid a +300 kg change at 2.9σ).
LOAD_ARM_BATCHES = 24
#: A restart keeps at least this many of the window's batches after the change point.
RESTART_MIN_SEED = 2
LOAD_PERSIST_MOVING = 9
#: Batch residual scales remembered for the running band, and the minimum before it applies.
LOAD_HISTORY = 60
LOAD_HISTORY_MIN = 10
#: The wind model's columns are used once the mass std with them is at most this multiple of the
#: std without them (classical, the same rows): the heading has varied enough (see _solution).
WIND_STD_RATIO_MAX = 1.5
#: Overrun efficiency models (with an overrun column, :func:`canmass.core.regress.overrun_force`):
#: the losses follow the power flow (1/η, the coefficient 0), a constant efficiency (η, the
#: coefficient 1/η − η), or the coefficient fitted. A model is kept while the fitted coefficient
#: is within OVERRUN_Z_KEEP kernel-sandwich sigmas of its value, and chosen within
#: OVERRUN_Z_ENTER. The efficiency is a property of the car: leaving a model takes strong
#: evidence (3σ excursions of the fitted coefficient from 0 happened on physics drives with few
#: batches).
OVERRUN_MODELS = ("1/eta", "eta", "fitted")
OVERRUN_Z_KEEP = 4.0
OVERRUN_Z_ENTER = 2.0
#: The two conventions the reported mass averages while the fitted coefficient is ambiguous,
#: and the weight below which the other one is left out (it would move the mass by < 0.1 g).
OVERRUN_CONVENTIONS = ("1/eta", "eta")
OVERRUN_WEIGHT_MIN = 1e-6
#: Bartlett bandwidth (s) of the batch-score covariance: batches whose mean row times are closer
#: than this are correlated with weight 1 − Δt/bandwidth (see module doc).
COV_BANDWIDTH_S = 30.0
#: Minimum number of consecutive batch groups of the fixed-b group covariance (see module doc);
#: between GROUPS and 2·GROUPS groups are kept, each holding an equal share of the batches.
GROUPS = 8
#: Batches kept individually for the jackknife leverage correction of the covariance.
JACK_MAX = 100
#: Filtered noise stds used when none are given (generic car, 1 Hz Butterworth): [A B] columns.
DEFAULT_NOISE_STD = (0.0, 0.01, 0.5, 20.0)


# --------------------------------------------------------------------------------------------
# batch-means sandwich covariance


def other_convention(model: str | None) -> str | None:
    """The overrun convention (OVERRUN_CONVENTIONS) that ``model`` is not; None when ``model``
    is not one of them (a fitted model, or none)."""
    if model not in OVERRUN_CONVENTIONS:
        return None
    return next(c for c in OVERRUN_CONVENTIONS if c != model)


def overrun_weight(z_used: float, z_other: float) -> float:
    """Posterior probability of the other overrun convention, equal priors: the fitted
    coefficient's likelihood ratio, ``1 / (1 + exp((z_other² − z_used²)/2))`` (z: the fitted
    coefficient's distance from each convention's value in its σ)."""
    e = 0.5 * (z_other * z_other - z_used * z_used)
    return 0.0 if e > 700.0 else 1.0 / (1.0 + math.exp(e))


def offset_weight(x: float, var: float, prior_var: float) -> float:
    """Posterior probability that the torque signal has an offset, against none (prior odds
    1:1): the Bayes factor of a coefficient ``x`` fitted with variance ``var`` under the prior
    ``N(0, prior_var)`` against it being 0, ``N(x; 0, var + prior_var) / N(x; 0, var)``. 0.5
    when the data cannot tell (``var`` not finite)."""
    if not (math.isfinite(x) and math.isfinite(var) and var > 0 and prior_var > 0):
        return 0.5
    log_bf = -0.5 * math.log1p(prior_var / var) + 0.5 * x * x * prior_var / (
        var * (var + prior_var)
    )
    if log_bf < -700.0:
        return 0.0
    return 1.0 if log_bf > 700.0 else 1.0 / (1.0 + math.exp(-log_bf))


def bartlett(dt: float, bandwidth: float) -> float:
    """Bartlett (triangular) kernel ``max(0, 1 − |Δt|/b)``: positive definite on the real line
    (the autocorrelation of a box), so the kernel-weighted score sum stays positive semidefinite
    for batches at any, irregular, times."""
    return max(0.0, 1.0 - abs(dt) / bandwidth)


def t_factor(nu: float) -> float:
    """``t_ν(0.97725)/2``: widens a std estimated with ν degrees of freedom so that ±2σ keeps
    its nominal 95.45 % coverage (Student t instead of normal). 1 for ν → ∞. ``stdtrit`` is
    the quantile ``scipy.stats.t.ppf`` computes (the same bits), without its ~0.1 ms of argument
    handling: this runs several times per batch."""
    if not nu > 0:
        return math.inf
    return float(stdtrit(nu, 0.977249868)) / 2.0


class ScoreStats:
    """Constant-memory batch-means (cluster) sandwich covariance for the current solution.

    Each batch ``k`` is summarised by ``W_k = [c_k | −M_k | n_k·I]`` (3×7) with ``M_k = Σ a aᵀ``,
    ``c_k = Σ a b`` and ``n_k = Σ w`` (row weights), so its score at ``x`` is ``u_k = W_k·ξ`` with
    ``ξ = [1, x, h]``. The last ``JACK_MAX`` summaries are kept individually, so their scores get
    the cluster-jackknife leverage correction ``ũ_k = (I − M_k·(AᵀA − C)⁻¹)⁻¹·u_k`` (CR3): a few
    strongly excited batches otherwise dominate the sum and make the plain sandwich too small.
    Older batches are folded into ``Q = Σ W_k ⊗ W_k`` (leverage is negligible by then); ``L``
    holds the kernel-weighted products ``k(t_k − t_j)·W_k ⊗ W_j`` of batches closer than the
    bandwidth, ``groups`` the summed ``W`` of GROUPS … 2·GROUPS consecutive batch groups (the
    fixed-b estimate). Cost and memory do not grow with the rows seen. Forgetting λ (per row)
    ages the linear sums by ``λ^k`` and the quadratic ones by ``λ^{2k}``.
    """

    def __init__(self, n: int = N_INPUTS, forgetting: float = 1.0) -> None:
        self.n = n
        self.forgetting = float(forgetting)
        w = 2 * n + 1
        self.bandwidth_s = COV_BANDWIDTH_S
        self.Q = np.zeros((n, w, n, w))
        self.L = np.zeros((n, w, n, w))  #: Σ k(Δt)·W_k ⊗ W_j over earlier batches j
        self.M = np.zeros((n, n))
        self.N = 0.0
        self.k_sum = 0.0  #: Σ ω_k (cluster age weights)
        self.k_sq = 0.0  #: Σ ω_k²
        self.clusters = 0
        self.ring: list[np.ndarray] = []  #: W of the last JACK_MAX batches
        self.recent: list[np.ndarray] = []  #: W of the batches within the bandwidth
        self.recent_t: list[float] = []  #: their mean row times
        self.last_t: float | None = None
        self.groups: list[np.ndarray] = []  #: summed W of consecutive batch groups
        self.group_n: list[int] = []  #: batches per group
        self.group_size = 1  #: batches per full group (doubles as the groups merge)
        self.revision = next(REVISIONS)  #: new with each batch (and on a restore)

    def add(self, a: np.ndarray, b: np.ndarray, t: np.ndarray) -> None:
        """Add one batch (cluster) of rows in time order."""
        self.revision = next(REVISIONS)
        k = a.shape[0]
        n = self.n
        lam = self.forgetting
        if lam < 1.0:
            f = lam**k
            w = lam ** (k - 1 - np.arange(k))
        else:
            f = 1.0
            w = np.ones(k)
        aw = a * w[:, None]
        m_k = aw.T @ a
        W = np.zeros((n, 2 * n + 1))
        W[:, 0] = aw.T @ b
        W[:, 1 : n + 1] = -m_k
        W[:, n + 1 :] = float(w.sum()) * np.eye(n)
        t_c = float(np.mean(t))
        if f != 1.0:
            self.Q *= f * f
            self.L *= f * f
            self.M *= f
            self.N *= f
            self.k_sum *= f
            self.k_sq *= f * f
            self.ring = [w_old * f for w_old in self.ring]
            self.recent = [w_old * f for w_old in self.recent]
        keep = [i for i, tj in enumerate(self.recent_t) if t_c - tj < self.bandwidth_s]
        self.recent = [self.recent[i] for i in keep]
        self.recent_t = [self.recent_t[i] for i in keep]
        for w_old, tj in zip(self.recent, self.recent_t, strict=True):
            self.L += bartlett(t_c - tj, self.bandwidth_s) * np.einsum("ia,jb->iajb", W, w_old)
        self.ring.append(W)
        if len(self.ring) > JACK_MAX:
            old = self.ring.pop(0)
            self.Q += np.einsum("ia,jb->iajb", old, old)
        self.M += m_k
        self.N += float(w.sum())
        self.k_sum += 1.0
        self.k_sq += 1.0
        self.clusters += 1
        self.recent.append(W)
        self.recent_t.append(t_c)
        self.last_t = float(t[-1])
        if f != 1.0:
            self.groups = [g * f for g in self.groups]
        if self.groups and self.group_n[-1] < self.group_size:
            self.groups[-1] = self.groups[-1] + W
            self.group_n[-1] += 1
        else:
            self.groups.append(W.copy())
            self.group_n.append(1)
        if len(self.groups) > 2 * GROUPS:  # halve the count: merge neighbours, double the size
            self.groups = [self.groups[i] + self.groups[i + 1] for i in range(0, 2 * GROUPS, 2)]
            self.group_n = [self.group_n[i] + self.group_n[i + 1] for i in range(0, 2 * GROUPS, 2)]
            self.group_size *= 2

    @property
    def effective_clusters(self) -> float:
        return 0.0 if self.k_sq == 0 else self.k_sum**2 / self.k_sq

    def covariance(
        self,
        x: np.ndarray,
        correction: np.ndarray,
        groups: bool = True,
        keep: Sequence[int] | None = None,
    ) -> np.ndarray | None:
        """Sandwich covariance of ``x`` or ``None`` with too few batches (K ≤ p + 1).

        ``keep``: the covariance of the model with only these input columns fitted, the others
        held at their ``x`` (0: left out; ``correction`` zero there; the result is zero outside
        the block of ``keep``): the batch summaries of such a model are linear maps of the full
        ones, ``ξ = T·ξ_sub`` with a held column's ``x_j`` moved into the constant."""
        n_full = self.n
        if keep is None:
            sel = list(range(n_full))
            q, lq, m, ring, grp = self.Q, self.L, self.M, self.ring, self.groups
        else:
            sel = sorted(int(j) for j in keep)
            x_full = np.asarray(x, dtype=float)
            t = np.zeros((2 * n_full + 1, 2 * len(sel) + 1))
            t[0, 0] = 1.0
            t[1 : n_full + 1, 0] = x_full
            for c, j in enumerate(sel):
                t[1 + j, 0] = 0.0
                t[1 + j, 1 + c] = 1.0
                t[n_full + 1 + j, 1 + len(sel) + c] = 1.0
            q = _map_pairs(self.Q[sel][:, :, sel], t)
            lq = _map_pairs(self.L[sel][:, :, sel], t)
            m = self.M[np.ix_(sel, sel)]
            ring = [w[sel] @ t for w in self.ring]
            grp = [w[sel] @ t for w in self.groups]
            x = x_full[sel]
            correction = np.asarray(correction)[np.ix_(sel, sel)]
        cov = self._covariance(q, lq, m, ring, grp, x, correction, groups)
        if cov is None or keep is None:
            return cov
        out = np.zeros((n_full, n_full))
        out[np.ix_(sel, sel)] = cov
        return out

    def _covariance(
        self,
        q: np.ndarray,
        lq: np.ndarray,
        m: np.ndarray,
        ring: list[np.ndarray],
        grp: list[np.ndarray],
        x: np.ndarray,
        correction: np.ndarray,
        groups: bool,
    ) -> np.ndarray | None:
        n = m.shape[0]
        k_eff = self.effective_clusters
        if k_eff <= n + 1 or self.N <= 0:
            return None
        try:
            bread = np.linalg.inv(m - correction)
        except np.linalg.LinAlgError:
            return None
        h = correction @ x / self.N
        xi = np.concatenate([[1.0], x, h])
        s = np.einsum("iajb,a,b->ij", q, xi, xi)
        if ring:
            ws = np.array(ring)
            u = ws @ xi  # (r, n)
            lev = np.eye(n)[None] + ws[:, :, 1 : n + 1] @ bread  # I − M_k·bread
            with contextlib.suppress(np.linalg.LinAlgError):  # keep the plain scores
                u = np.linalg.solve(lev, u[:, :, None])[:, :, 0]
            s = s + u.T @ u
        s1 = np.einsum("iajb,a,b->ij", lq, xi, xi)
        s = s + s1 + s1.T
        nu = k_eff - n
        cov = bread @ s @ bread.T * ((k_eff - 1.0) / k_eff) * t_factor(nu) ** 2
        g = len(grp)
        if groups and g >= GROUPS and self.forgetting == 1.0:
            wg = np.array(grp)
            ug = wg @ xi
            lev = np.eye(n)[None] + wg[:, :, 1 : n + 1] @ bread
            with contextlib.suppress(np.linalg.LinAlgError):
                ug = np.linalg.solve(lev, ug[:, :, None])[:, :, 0]
            cov_g = bread @ (ug.T @ ug) @ bread.T * ((g - 1.0) / g) * t_factor(g - 1.0) ** 2
            if cov_g[MASS_INDEX, MASS_INDEX] > cov[MASS_INDEX, MASS_INDEX]:
                cov = cov_g
        return 0.5 * (cov + cov.T)

    def to_dict(self) -> dict[str, Any]:
        return {
            "n": self.n,
            "forgetting": self.forgetting,
            "bandwidth_s": self.bandwidth_s,
            "Q": self.Q.reshape(-1).tolist(),
            "L": self.L.reshape(-1).tolist(),
            "M": self.M.reshape(-1).tolist(),
            "N": self.N,
            "k_sum": self.k_sum,
            "k_sq": self.k_sq,
            "clusters": self.clusters,
            "ring": [w.reshape(-1).tolist() for w in self.ring],
            "recent": [w.reshape(-1).tolist() for w in self.recent],
            "recent_t": list(self.recent_t),
            "groups": [w.reshape(-1).tolist() for w in self.groups],
            "group_n": list(self.group_n),
            "group_size": self.group_size,
            "last_t": self.last_t,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ScoreStats:
        obj = cls(int(d["n"]), float(d["forgetting"]))
        if "bandwidth_s" not in d or float(d["bandwidth_s"]) != obj.bandwidth_s:
            raise ValueError("covariance state was made with another kernel bandwidth")
        shape = (obj.n, 2 * obj.n + 1)
        obj.Q = np.array(d["Q"], dtype=float).reshape(obj.Q.shape)
        obj.L = np.array(d["L"], dtype=float).reshape(obj.L.shape)
        obj.M = np.array(d["M"], dtype=float).reshape(obj.M.shape)
        obj.N = float(d["N"])
        obj.k_sum = float(d["k_sum"])
        obj.k_sq = float(d["k_sq"])
        obj.clusters = int(d["clusters"])
        obj.ring = [np.array(w, dtype=float).reshape(shape) for w in d["ring"]]
        obj.recent = [np.array(w, dtype=float).reshape(shape) for w in d["recent"]]
        obj.recent_t = [float(z) for z in d["recent_t"]]
        obj.groups = [np.array(w, dtype=float).reshape(shape) for w in d["groups"]]
        obj.group_n = [int(z) for z in d["group_n"]]
        obj.group_size = int(d["group_size"])
        obj.last_t = None if d["last_t"] is None else float(d["last_t"])
        obj.revision = next(REVISIONS)
        return obj


def _honest(cov: np.ndarray, sandwich: np.ndarray | None, index: int) -> float:
    """The larger of the classical and the batch-means sandwich variance of ``x[index]``; inf
    without a sandwich (too few batches) or for a variance that is not a finite number >= 0."""
    if sandwich is None:
        return math.inf
    var = max(float(cov[index, index]), float(sandwich[index, index]))
    return var if var >= 0 and math.isfinite(var) else math.inf


def _mixture(m: float, var: float, m_o: float, var_o: float, w: float) -> tuple[float, float]:
    """Mean and variance of the mixture ``(1 − w)·N(m, var) + w·N(m_o, var_o)``: each part's
    variance plus its spread about the mean."""
    mean = (1.0 - w) * m + w * m_o
    return mean, (1.0 - w) * (var + (m - mean) ** 2) + w * (var_o + (m_o - mean) ** 2)


def _map_pairs(q: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``Σ_ab q[i,a,j,b]·t[a,c]·t[b,d]``: products of batch summaries ``W ⊗ W`` mapped by
    ``ξ = T·ξ_sub`` (two tensordots; one three-operand einsum loops over every index at once
    and cost ~30× more on the hot path)."""
    x = np.tensordot(q, t, axes=([1], [0]))  # (i, j, b, c)
    x = np.tensordot(x, t, axes=([2], [0]))  # (i, j, c, d)
    return x.transpose(0, 2, 1, 3)


# --------------------------------------------------------------------------------------------
# the estimator


def _unrows(w: dict[str, Any], n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return (
        np.array(w["t"], dtype=float).reshape(-1),
        np.array(w["A"], dtype=float).reshape(-1, n),
        np.array(w["B"], dtype=float).reshape(-1),
    )


def _ls_fit(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Ordinary least squares; ``ValueError`` when the inputs are rank deficient."""
    if a.shape[0] <= a.shape[1]:
        raise ValueError("fewer rows than unknowns")
    x, _, rank, sv = np.linalg.lstsq(a, b, rcond=None)
    if rank < a.shape[1] or sv[-1] <= 1e-12 * sv[0]:
        raise ValueError("input columns are rank deficient")
    return x


class MassEstimator:
    """Noise-scaled incremental TLS mass estimator (the paper's scheme, IV-E), see module doc."""

    method = "tls"

    def __init__(
        self,
        settings: EstimatorSettings,
        *,
        mass_min_kg: float,
        mass_max_kg: float,
        noise_std: Sequence[float] | None = None,
        mass_prior_kg: float | None = None,
        rows_hz: float = 10.0,
        overrun_column: int | None = None,
        overrun_alt: float = 0.0,
        torque_column: int | None = None,
        torque_prior_nm: float = 0.0,
    ) -> None:
        if not mass_min_kg < mass_max_kg:
            raise ValueError(f"mass_min_kg {mass_min_kg} must be below mass_max_kg {mass_max_kg}")
        self.settings = settings
        self._memo_state: tuple[int, int] | None = None  #: see :meth:`_memo`
        self._memo_vals: dict[tuple, Any] = {}
        #: after a load change, what was known before it of the columns a load does not alter
        #: (column → value; :meth:`_model_x`) and its covariance (n × n); None: nothing
        self._env: dict[int, float] | None = None
        self._env_cov: np.ndarray | None = None
        self.mass_min_kg = float(mass_min_kg)
        self.mass_max_kg = float(mass_max_kg)
        std = DEFAULT_NOISE_STD if noise_std is None else tuple(float(s) for s in noise_std)
        if len(std) < N_INPUTS + 1:
            raise ValueError(f"noise_std needs at least {N_INPUTS + 1} values, got {len(std)}")
        #: inputs per row: the model's 3 (eq. 13) and any extra columns (the wind model's 2);
        #: one noise std per column of ``[A B]`` fixes it
        self.n_inputs = len(std) - 1
        if overrun_column is not None and not N_INPUTS <= overrun_column < self.n_inputs:
            raise ValueError(
                f"overrun_column {overrun_column} is not an extra column ({N_INPUTS}.."
                f"{self.n_inputs - 1})"
            )
        #: the column of the overrun force (exact) and its coefficient under a constant
        #: efficiency, 1/η − η (see OVERRUN_MODELS); None: no such column
        self.overrun_column = overrun_column
        self.overrun_alt = float(overrun_alt)
        if torque_column is not None and (
            not N_INPUTS <= torque_column < self.n_inputs or torque_column == overrun_column
        ):
            raise ValueError(f"torque_column {torque_column} is not a free extra column")
        if torque_column is not None and not (
            math.isfinite(torque_prior_nm) and torque_prior_nm > 0
        ):
            raise ValueError(
                f"torque_prior_nm must be > 0 with a torque column, got {torque_prior_nm}"
            )
        #: the column of the force per N·m of torque signal (exact) and the prior std of its
        #: coefficient, the torque signal's offset (N·m; see :meth:`_with_prior`); None: none
        self.torque_column = torque_column
        self.torque_prior_nm = float(torque_prior_nm)
        extra = tuple(sorted(j for j in (overrun_column, torque_column) if j is not None))
        self.exact_columns: tuple[int, ...] = (*EXACT_COLUMNS, *extra)
        self._wind_cols = [
            j for j in range(N_INPUTS, self.n_inputs) if j not in (overrun_column, torque_column)
        ]
        self._overrun = OVERRUN_MODELS[0]  #: a property of the car: kept over load changes
        #: the fitted coefficient's z against each convention, after the latest choice (or None)
        self._overrun_z: dict[str, float] | None = None
        self._xo_value = 0.0  #: the overrun column's coefficient in use
        self.noise_std_config: tuple[float, ...] = std
        self.noise_std: tuple[float, ...] = std  #: current (measured online where available)
        #: ``f(t) -> column noise stds or None``, asked at each batch's last row time (the
        #: pipeline's :class:`canmass.core.noise.NoiseMeter`); None: the stds stay as given.
        self.noise_source: Callable[[float], Sequence[float] | None] | None = None
        self.mass_prior_kg = None if mass_prior_kg is None else float(mass_prior_kg)
        self.rows_hz = float(rows_hz)
        self.batch_rows = max(self.n_inputs + 2, round(settings.batch_s * self.rows_hz))
        self.max_rows = MAX_BUFFER_BATCHES * self.batch_rows
        self.excitation_max = (
            DEFAULT_EXCITATION_MAX if settings.excitation_max is None else settings.excitation_max
        )
        self._buf_t = np.zeros(0)
        self._buf_a = np.zeros((0, self.n_inputs))
        self._buf_b = np.zeros(0)
        self._need = self.batch_rows
        self.counters: dict[str, int] = {
            "rows_in": 0,
            "rows_nonfinite": 0,
            "rows_outliers": 0,
            "rows_dropped": 0,
            "batches_tried": 0,
            "batches_accepted": 0,
            "batches_degenerate": 0,
            "batches_outliers": 0,
            "batches_no_excitation": 0,
            "load_changes": 0,
            "noise_updates": 0,
        }
        self._sig_hist: list[float] = []
        self._window: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (t, A, B) per batch
        self._alarm = 0
        self._alarm_sign = 0.0
        self._armed = LOAD_ARM_BATCHES  # the start counts as a standstill
        self._stop_t = -math.inf  #: data time of the latest standstill not yet seen by a batch
        self._last_stop = -math.inf  #: data time of the latest standstill a batch has seen
        self._load_change = False
        self._valid = False
        self._restart()
        self._status = Status.NO_DATA
        self._mass = self._default_mass()
        self._std = self._range_std()

    # -- solver hooks (the RLS baseline overrides these) ---------------------------------------
    def _new_solver(self) -> IncrementalTLS | RecursiveLS:
        return IncrementalTLS(
            self.n_inputs,
            self.noise_std,
            self.exact_columns,
            self.settings.forgetting,
            adapt_output=True,
        )

    def _fit(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Fit of one batch or window on the model's own columns (``a`` has ``N_INPUTS``)."""
        std = (*self.noise_std[:N_INPUTS], self.noise_std[-1])
        return tls_solve(a, b, std, EXACT_COLUMNS, adapt_output=True).x

    def _full_solution(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """``(x, classical covariance, noise correction C)`` of all columns, or None."""
        solver = self.solver
        assert isinstance(solver, IncrementalTLS)
        try:
            r = solver.result()
        except ValueError:
            return None
        return r.x, r.covariance, r.correction

    def _sub_solution(
        self, keep: list[int], fixed: dict[int, float]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """``(x, classical covariance, C)`` of the columns ``keep`` (sorted; ``fixed`` columns
        held at their values, the others left out) on the same rows, or None."""
        solver = self.solver
        assert isinstance(solver, IncrementalTLS)
        try:
            r = solver.sub_result(keep, fixed)
        except ValueError:
            return None
        return r.x, r.covariance, r.correction

    def _columns(
        self, wind: bool, overrun: str, torque: bool = True
    ) -> tuple[list[int], dict[int, float]]:
        """Fitted columns and held ones (column → value) of a model: the paper's 3, the wind's
        two with ``wind``, the torque offset's with ``torque``, the overrun column as
        ``overrun`` (one of OVERRUN_MODELS) says."""
        keep = list(range(N_INPUTS)) + (self._wind_cols if wind else [])
        if self.torque_column is not None and torque:
            keep.append(self.torque_column)
        fixed: dict[int, float] = {}
        xo = self.overrun_column
        if xo is not None and overrun == "fitted":
            keep.append(xo)
        elif xo is not None and overrun == "eta":
            fixed[xo] = self.overrun_alt
        return sorted(keep), fixed

    def _memo(self, key: tuple, compute: Callable[[], Any]) -> Any:
        """``compute()`` once per state of the solver and the batch summaries: the models'
        solutions and honest variances are asked for several times on one state (the choices
        and the refresh after a batch, the load test before the next); the arrays returned
        are shared, not to be changed."""
        state = (self.solver.revision, self.stats.revision)
        if state != self._memo_state:
            self._memo_state = state
            self._memo_vals = {}
        if key not in self._memo_vals:
            self._memo_vals[key] = compute()
        return self._memo_vals[key]

    def _model(
        self, wind: bool, overrun: str, torque: bool = True
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int] | None] | None:
        """``(x, classical covariance, noise correction C, keep)`` of a model (:meth:`_columns`),
        padded to all columns (a held column at its value), or None; ``keep`` None: all."""
        return self._memo(
            ("model", wind, overrun, torque), lambda: self._solve_model(wind, overrun, torque)
        )

    def _model_var(
        self,
        wind: bool,
        overrun: str,
        groups: bool = True,
        index: int = MASS_INDEX,
        torque: bool = True,
    ) -> float:
        """:meth:`_honest_var` of a model's ``x[index]`` (inf when it has no solution): its own
        fit's, also after a load change (:meth:`_model_x`), with the torque offset's prior
        (:meth:`_with_prior`) where the model fits the offset."""
        sol = self._model(wind, overrun, torque)
        if sol is None:
            return math.inf
        sandwich = self._sandwich(wind, overrun, groups, torque)
        if sandwich is not None:
            sandwich = self._with_prior(sandwich, sol[3])
        return _honest(self._with_prior(sol[1], sol[3]), sandwich, index)

    def _with_prior(self, cov: np.ndarray, keep: list[int] | None) -> np.ndarray:
        """A model's covariance after the torque offset's prior (beyond the paper).

        The torque signal of an ECU is a model value. Its friction and pumping terms can be a few
        N·m off, and that error reaches the force through the gear ratio. It is largest in the
        low gears, where the strong accelerations are, so it does not average out: +5 N·m read
        sporty drives 0.6 % high, with ±2σ holding the truth in 37 % of the VALID reports.
        The offset is one more exact column (the force of one N·m, :mod:`canmass.core.regress`)
        with a Gaussian prior ``N(0, torque_prior_nm²)``. Its update is a measurement of the
        coefficient as 0: ``x ← x − Σ·e·x_T/(Σ_TT + σ_T²)``, ``Σ ← Σ − Σ·e·eᵀ·Σ/(Σ_TT + σ_T²)``
        (``e`` the column's unit vector, Σ the fit's covariance). Where the gears vary, the data
        tell the offset and the prior hardly counts. On a drive in a few high gears the column
        is nearly the constant one (``m·f_r``'s), the data cannot tell the offset, and the prior
        holds it near 0 with a std that still counts in the mass's."""
        prior = self._prior_update(cov, keep)
        if prior is None:
            return cov
        _, c, denom = prior
        return cov - np.outer(c, c) / denom

    def _prior_x(self, x: np.ndarray, cov: np.ndarray | None, keep: list[int] | None) -> np.ndarray:
        """``x`` after the torque offset's prior (:meth:`_with_prior`; ``cov`` the fit's)."""
        prior = self._prior_update(cov, keep)
        if prior is None:
            return x
        j, c, denom = prior
        xp = x - c * (float(x[j]) / denom)
        return xp if np.all(np.isfinite(xp)) else x

    def _prior_update(
        self, cov: np.ndarray | None, keep: list[int] | None
    ) -> tuple[int, np.ndarray, float] | None:
        """``(j, Σ·e, Σ_TT + σ_T²)`` of the prior's update (:meth:`_with_prior`), or None: no
        torque column, not fitted by this model, or no usable covariance."""
        j = self.torque_column
        if j is None or cov is None or (keep is not None and j not in keep):
            return None
        denom = float(cov[j, j]) + self.torque_prior_nm**2
        if not (math.isfinite(denom) and denom > 0):
            return None
        return j, cov[:, j], denom

    def _sandwich(
        self, wind: bool, overrun: str, groups: bool = True, torque: bool = True
    ) -> np.ndarray | None:
        """A model's batch-means sandwich covariance (:meth:`ScoreStats.covariance`; None: no
        solution, or too few batches), once per state: :meth:`_model_var` and
        :meth:`_model_cov` both need it."""

        def sandwich() -> np.ndarray | None:
            sol = self._model(wind, overrun, torque)
            return None if sol is None else self.stats.covariance(sol[0], sol[2], groups, sol[3])

        return self._memo(("sandwich", wind, overrun, groups, torque), sandwich)

    def _model_cov(self, wind: bool, overrun: str, torque: bool = True) -> np.ndarray | None:
        """A model's covariance matrix (None: no solution): the batch-means sandwich where there
        is one and its mass variance is at least the classical one, else the classical."""
        sol = self._model(wind, overrun, torque)
        if sol is None:
            return None
        c, s = sol[1], self._sandwich(wind, overrun, torque=torque)
        return s if s is not None and s[MASS_INDEX, MASS_INDEX] >= c[MASS_INDEX, MASS_INDEX] else c

    def _model_x(self, wind: bool, overrun: str, torque: bool = True) -> np.ndarray | None:
        """A model's ``x`` (None: no solution): its own fit, and after a load change that fit
        updated with what was known before the change of the columns a load does not alter
        (:attr:`_env`: the drag coefficient and, if it was in use, the wind; the car's shape
        and the weather), taken as a measurement of them with their covariance then:
        ``x ← x + K·(x_env − H·x)``, ``K = Σ·Hᵀ(H·Σ·Hᵀ + Σ_env)⁻¹`` (Σ: :meth:`_model_cov`).

        Fitted to the few batches after a change alone, the wind's unknowns were poorly
        determined and moved the mass by 1–2 % for minutes (on 24 load-change drives, 20 were
        back within 1 % of the new mass within 300 s; with this, 22). The new rows decide how
        much they add, and the earlier knowledge's weight fades as they accumulate. The std
        reported stays the own fit's (:meth:`_model_var`): with the update's smaller one, the
        ±2σ of the VALID reports after a change held the truth in 89 % of them, with the own
        fit's in 95 %."""

        def fuse() -> np.ndarray | None:
            sol = self._model(wind, overrun, torque)
            if sol is None:
                return None
            x, _, _, keep = sol
            if self.torque_column is None and (self._env is None or self._env_cov is None):
                return x
            cov = self._model_cov(wind, overrun, torque)
            return self._prior_x(self._env_x(x, cov, keep), cov, keep)

        return self._memo(("x", wind, overrun, torque), fuse)

    def _env_x(self, x: np.ndarray, cov: np.ndarray | None, keep: list[int] | None) -> np.ndarray:
        """``x`` updated with what was known before a load change (:meth:`_model_x`; ``cov``
        the fit's); ``x`` itself without such knowledge or a usable covariance."""
        env, env_cov = self._env, self._env_cov
        if env is None or env_cov is None or cov is None:
            return x
        fitted = range(self.n_inputs) if keep is None else keep
        h = [j for j in sorted(env) if j in fitted]
        if not h:
            return x
        try:
            gain = np.linalg.solve(cov[np.ix_(h, h)] + env_cov[np.ix_(h, h)], cov[h, :]).T
        except np.linalg.LinAlgError:
            return x
        xf = x + gain @ (np.array([env[j] for j in h]) - x[h])
        return xf if np.all(np.isfinite(xf)) else x

    def _environment(self) -> tuple[dict[int, float], np.ndarray] | None:
        """What a load change leaves alone, from the solution in use (:meth:`_model_x`, so a
        second change carries what the first knew): the drag coefficient and, in use, the
        wind model's unknowns, with the own fit's covariance (:meth:`_model_cov`). None: no
        solution, or parked since the (re)start: the wind may be another day's, and the drag
        coefficient was fitted together with it (carried over alone into a model without that
        wind, it cost up to 0.4 % on drives after a restore)."""
        x = self._model_x(self._wind_used, self._overrun)
        cov = self._model_cov(self._wind_used, self._overrun)
        if x is None or cov is None or not self._weather_known:
            return None
        cols = [DRAG_INDEX] + (self._wind_cols if self._wind_used else [])
        if not (all(math.isfinite(float(x[j])) for j in cols) and np.all(np.isfinite(cov))):
            return None
        return {j: float(x[j]) for j in cols}, np.array(cov, dtype=float)

    def _solve_model(
        self, wind: bool, overrun: str, torque: bool = True
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int] | None] | None:
        keep, fixed = self._columns(wind, overrun, torque)
        if len(keep) == self.n_inputs:
            full = self._full_solution()
            return None if full is None else (*full, None)
        sub = self._sub_solution(keep, fixed)
        if sub is None:
            return None
        n = self.n_inputs
        x, cov, corr = np.zeros(n), np.zeros((n, n)), np.zeros((n, n))
        x[keep] = sub[0]
        for j, v in fixed.items():
            x[j] = v
        cov[np.ix_(keep, keep)] = sub[1]
        corr[np.ix_(keep, keep)] = sub[2]
        return x, cov, corr, keep

    def _solution(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int] | None] | None:
        """``(x, classical covariance, noise correction C, keep)`` of the model in use, or None:
        the wind model's columns once :meth:`_choose_model` has switched to them (until then,
        and on a straight road for good, the paper's model answers), the overrun column as
        :meth:`_choose_overrun` decided."""
        return self._model(self._wind_used, self._overrun)

    def _base_solution(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int] | None] | None:
        """The same of the model's own ``N_INPUTS`` columns (the overrun column as in use, no
        torque offset)."""
        return self._model(False, self._overrun, torque=False)

    def _choose_model(self) -> None:
        """Switch to the full model (the wind model's columns) once its honest mass variance
        (the larger of classical and batch-means sandwich, as reported) is at most
        ``WIND_STD_RATIO_MAX``² times that of the model's own columns fitted to the same rows,
        i.e. once the heading has varied enough to tell the wind from the mass. Made once per
        solver (no flapping between the two); called after each accepted batch."""
        if not self._wind_cols or self._wind_used:
            return
        if self._model(True, self._overrun) is None:
            return
        var_f = self._model_var(True, self._overrun)
        var_b = self._model_var(False, self._overrun)
        if math.isfinite(var_f) and var_f <= WIND_STD_RATIO_MAX**2 * var_b:
            self._wind_used = True

    def _choose_overrun(self) -> None:
        """Pick the overrun efficiency model (OVERRUN_MODELS) from the overrun column's fitted
        coefficient ``d`` and its kernel-sandwich std: the current model stays while ``d`` is
        within ``OVERRUN_Z_KEEP`` σ of its value; otherwise the first of 1/η (``d = 0``) and η
        (``d = 1/η − η``) within ``OVERRUN_Z_ENTER`` σ is taken, else the fitted ``d``. Tested
        from ``VALID_MIN_BATCHES`` batches on, after each accepted batch.

        Why: the overrun rows carry most of the decelerations, so leaving them out costs mass
        information, but a car whose overrun force is not ``T·i/(η·r)`` biases the mass by
        up to 1–2 %. Fitted, the coefficient is known to a few hundredths within minutes, so
        the two usual conventions are told apart and the chosen one keeps all the information."""
        xo = self.overrun_column
        self._overrun_z = None
        if xo is None or self.updates < VALID_MIN_BATCHES:
            return
        sol = self._model(self._wind_used, "fitted")
        if sol is None:
            return
        d = float(sol[0][xo])
        var = self._model_var(self._wind_used, "fitted", groups=False, index=xo)  # the kernel one
        if not (math.isfinite(d) and math.isfinite(var) and var > 0):
            return
        sd = math.sqrt(var)
        z = {"1/eta": d / sd, "eta": (d - self.overrun_alt) / sd}
        self._overrun_z = z
        if abs(z.get(self._overrun, math.inf)) <= OVERRUN_Z_KEEP:
            return
        self._overrun = next((m for m in z if abs(z[m]) <= OVERRUN_Z_ENTER), "fitted")

    def _average_overrun(self, m: float, var: float) -> tuple[float, float]:
        """Mass and variance averaged over the two overrun conventions (beyond the paper).

        The hysteresis of :meth:`_choose_overrun` keeps the model in use until the evidence
        is strong, and the two conventions' masses differ by about a percent. While the fitted
        coefficient lies between them (its σ is 0.03–0.06 after 5–10 minutes, the conventions
        are 1/η − η ≈ 0.15 apart), reporting one of them alone is biased whenever the car
        follows the other, with a std that does not know it. So the reported mass is the
        mixture of both with the weight :func:`overrun_weight` gives the other, and its
        variance the mixture's (each model's variance plus its spread about the mean). Once
        one convention is rejected, its weight is nil; a fitted model is reported as is."""
        weighed = self._other_convention()
        if weighed is None or weighed[1] < OVERRUN_WEIGHT_MIN:
            return m, var
        other, w = weighed
        alt = self._model(self._wind_used, other)
        if alt is None:
            return m, var
        x_o = self._model_x(self._wind_used, other)
        assert x_o is not None  # the model has a solution
        m_o = float(x_o[MASS_INDEX])
        var_o = self._model_var(self._wind_used, other)
        if not (math.isfinite(m_o) and math.isfinite(var_o)):
            return m, var
        return _mixture(m, var, m_o, var_o, w)

    def _average_torque(self, m: float, var: float) -> tuple[float, float]:
        """Mass and variance averaged over a torque signal with an offset (the model with its
        column and prior, :meth:`_with_prior`) and one without, by their evidence
        (:func:`offset_weight`; beyond the paper).

        The prior says how large an offset would be, not that there is one: many torque
        signals are right, and fitting an offset that is not there costs mass information (the
        column trades with the mass; on the accuracy benchmark's drives, which have none, the
        median error rose from 0.24 to 0.35 %). Where the data show an offset clearly (sporty
        drives, many gears: ±1 N·m), its model takes all the weight; where they cannot tell
        (a few high gears), the two are mixed, with their spread in the variance."""
        j = self.torque_column
        if j is None:
            return m, var
        wind, overrun = self._wind_used, self._overrun
        x0 = self._model_x(wind, overrun, torque=False)
        var0 = self._model_var(wind, overrun, torque=False)
        if self._model(wind, overrun) is None or x0 is None or not math.isfinite(var0):
            return m, var
        return _mixture(float(x0[MASS_INDEX]), var0, m, var, self._offset_weight())

    def _offset_weight(self) -> float:
        """:func:`offset_weight` of the model in use: its fitted offset and that fit's own
        honest variance, without the prior (0.5 without a torque column or a solution)."""

        def weight() -> float:
            j = self.torque_column
            sol = self._model(self._wind_used, self._overrun)
            if j is None or sol is None:
                return 0.5
            var_t = _honest(sol[1], self._sandwich(self._wind_used, self._overrun), j)
            return offset_weight(float(sol[0][j]), var_t, self.torque_prior_nm**2)

        return self._memo(("offset weight", self._wind_used, self._overrun), weight)

    @property
    def torque_offset(self) -> tuple[float, float, float] | None:
        """The torque signal's offset (N·m) fitted with its prior, its std, and the weight the
        reported mass gives a signal with an offset (:meth:`_offset_weight`); None: no column
        or no solution."""
        j = self.torque_column
        if j is None:
            return None
        x = self._model_x(self._wind_used, self._overrun)
        if x is None:
            return None
        var = self._model_var(self._wind_used, self._overrun, index=j)
        return float(x[j]), math.sqrt(var), self._offset_weight()

    def _other_convention(self) -> tuple[str, float] | None:
        """The overrun convention not in use and its weight, or None (no choice made yet, or a
        fitted model in use)."""
        z = self._overrun_z
        other = other_convention(self._overrun)
        if z is None or other is None:
            return None
        return other, overrun_weight(z[self._overrun], z[other])

    @property
    def overrun_weight(self) -> float:
        """The weight the reported mass gives the overrun convention not in use (0: none)."""
        weighed = self._other_convention()
        return 0.0 if weighed is None else weighed[1]

    @property
    def overrun_model(self) -> str | None:
        """The overrun efficiency model in use (one of OVERRUN_MODELS; None: no such column)."""
        return None if self.overrun_column is None else self._overrun

    @property
    def overrun_coefficient(self) -> float:
        """The overrun column's coefficient in use, ``1/η − k`` (k: the overrun efficiency)."""
        return self._xo_value

    def _honest_var(
        self,
        x: np.ndarray,
        cov: np.ndarray,
        corr: np.ndarray,
        keep: list[int] | None,
        groups: bool = True,
        index: int = MASS_INDEX,
    ) -> float:
        """The variance :meth:`mass_std` reports for one solution's ``x[index]`` (inf if none)."""
        return _honest(cov, self.stats.covariance(x, corr, groups, keep), index)

    # -- helpers ------------------------------------------------------------------------------
    def _restart(self) -> None:
        self._wind_used = False
        self._env = None
        self._env_cov = None
        #: the wind the solver's rows carry is today's: no parking (a restore or a long gap)
        #: since the (re)start
        self._weather_known = True
        self.solver = self._new_solver()
        self.stats = ScoreStats(self.n_inputs, self.settings.forgetting)
        self.updates = 0
        self._window = []
        self._held: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._alarm = 0
        self._alarm_sign = 0.0
        self._run_rejects = 0
        self._ref_std = math.inf  #: mass std at the latest standstill (the armed test's)
        #: VALID reached since this (re)start (see :meth:`_load_testable`)
        self._established = False

    def _default_mass(self) -> float:
        if self.mass_prior_kg is not None:
            return self.mass_prior_kg
        return 0.5 * (self.mass_min_kg + self.mass_max_kg)

    def _range_std(self) -> float:
        """Std of a uniform distribution over the plausible range (the 'know nothing' std)."""
        return (self.mass_max_kg - self.mass_min_kg) / math.sqrt(12.0)

    # -- input --------------------------------------------------------------------------------
    def update(self, t: np.ndarray, A: np.ndarray, B: np.ndarray) -> None:
        """Add gated, valid 10 Hz rows in time order (``t (k,)``, ``A (k, n_inputs)``, ``B (k,)``).

        Rows holding NaN/inf are dropped and counted (``counters['rows_nonfinite']``); a shape
        mismatch is a programming error and raises ``ValueError``.
        """
        tt = np.asarray(t, dtype=float).reshape(-1)
        aa = np.asarray(A, dtype=float)
        bb = np.asarray(B, dtype=float).reshape(-1)
        if aa.ndim == 1 and aa.size == self.n_inputs:
            aa = aa.reshape(1, self.n_inputs)
        if aa.ndim != 2 or aa.shape[1] != self.n_inputs or not (aa.shape[0] == bb.size == tt.size):
            raise ValueError(
                f"update needs t (k,), A (k, {self.n_inputs}), B (k,); got {tt.shape}, {aa.shape}, "
                f"{bb.shape}"
            )
        if tt.size == 0:
            return
        ok = np.isfinite(aa).all(axis=1) & np.isfinite(bb) & np.isfinite(tt)
        self.counters["rows_in"] += int(tt.size)
        if not ok.all():
            self.counters["rows_nonfinite"] += int((~ok).sum())
            tt, aa, bb = tt[ok], aa[ok], bb[ok]
        self._buf_t = np.concatenate([self._buf_t, tt])
        self._buf_a = np.vstack([self._buf_a, aa])
        self._buf_b = np.concatenate([self._buf_b, bb])
        while self._buf_t.size >= self._need:
            self._try_batch()

    def note_stop(self, t: float, parked: bool = False) -> None:
        """The vehicle stood still at data time ``t`` (or the data had a gap): the next batch
        whose last row is later arms the load-change test for ``LOAD_ARM_BATCHES`` batches.
        ``parked``: for long enough that the wind in the solver's rows may be another day's
        (a load change after it carries nothing over, :meth:`_environment`)."""
        self._stop_t = max(self._stop_t, float(t))
        if parked:
            self._weather_known = False

    def set_noise_std(self, noise_std: Sequence[float]) -> bool:
        """Use new column noise stds from now on (the solver keeps its rows, rescaled exactly).

        Changes below ``NOISE_UPDATE_REL`` in every column are ignored (no churn); returns
        whether the stds changed. ``ValueError`` for a wrong length or an invalid std.
        """
        std = tuple(float(s) for s in noise_std)
        if len(std) != self.n_inputs + 1:
            raise ValueError(f"noise_std needs {self.n_inputs + 1} values, got {len(std)}")
        if not all(math.isfinite(s) and s >= 0 for s in std):
            raise ValueError(f"noise_std must be finite and >= 0, got {std}")
        rel = max(
            (abs(n / o - 1.0) for n, o in zip(std, self.noise_std, strict=True) if o > 0),
            default=0.0,
        )
        if rel < NOISE_UPDATE_REL:
            return False
        if isinstance(self.solver, IncrementalTLS):
            self.solver.rescale(std)
        self.noise_std = std
        self.counters["noise_updates"] += 1
        return True

    def _try_batch(self) -> None:
        """Outlier treatment + excitation test on the first ``_need`` buffered rows; accept them
        or buffer more. Batches are cut by row count only, so the result does not depend on how
        the rows are split across :meth:`update` calls; the noise stds are asked for at the time
        of the batch's last row, which is just as independent of the splitting."""
        n = self._need
        a, b, t = self._buf_a[:n], self._buf_b[:n], self._buf_t[:n]
        if self.noise_source is not None:
            std = self.noise_source(float(t[-1]))
            if std is not None:
                self.set_noise_std(std)
        if self._stop_t > -math.inf and t[-1] > self._stop_t:
            self._arm(self._stop_t, fresh=self._armed == 0)
            self._stop_t = -math.inf
        self.counters["batches_tried"] += 1
        reason = None
        # the batch's band and excitation use the model's own columns: extra ones (the wind
        # model's) are nearly constant multiples of v within 5 s and would make it degenerate
        base = a[:, :N_INPUTS]
        bo = b  # the batch's own fits see B with the overrun force as in use
        if self.overrun_column is not None and self._xo_value:
            bo = b - self._xo_value * a[:, self.overrun_column]
        try:
            res = outlier_treatment(
                base, bo, self._fit, self.settings.outlier_band_sigma, self.settings.outlier_passes
            )
        except ValueError:
            reason = "batches_degenerate"
        else:
            kept = int(res.mask.sum())
            if kept < max(MIN_KEPT_FRACTION * n, self.n_inputs + 2):
                reason = "batches_outliers"
            else:
                ac, bc, tc = a[res.mask], b[res.mask], t[res.mask]
                e = bo[res.mask] - base[res.mask] @ res.x
                mref = self._mass if self.updates else abs(float(res.x[MASS_INDEX]))
                if self.updates == 0 and self.mass_prior_kg is not None:
                    mref = self.mass_prior_kg
                rel = relative_excitation(base[res.mask], e, mref, MASS_INDEX)
                if not rel <= self.excitation_max:
                    reason = "batches_no_excitation"
        if reason is None:
            self.counters["rows_outliers"] += int(n - kept)
            self._consume(n)
            self._need = self.batch_rows
            self._accept(ac, bc, tc)
            return
        self.counters[reason] += 1
        if n + self.batch_rows <= self.max_rows:
            self._need = n + self.batch_rows
        else:  # slide: the oldest batch leaves, the window keeps its size
            self.counters["rows_dropped"] += self.batch_rows
            self._consume(self.batch_rows)
            self._need = n

    def _consume(self, k: int) -> None:
        self._buf_t = self._buf_t[k:]
        self._buf_a = self._buf_a[k:]
        self._buf_b = self._buf_b[k:]

    def _feed(self, a: np.ndarray, b: np.ndarray, t: np.ndarray) -> None:
        self.solver.update(a, b)
        self.stats.add(a, b, t)
        self.updates += 1
        self.counters["batches_accepted"] += 1

    def _window_scores(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per window batch: ``g_k = A2ᵀ·e`` and ``M2_k = A2ᵀA2`` with ``A2 = [g·cos α, a_CAN]``
        and ``e = B − A·x`` the residual against the running solution (plus the window's
        ``AᵀA`` of the model's own columns), after a robust band
        (:func:`outlier_treatment` with LS) on the whole window: a curve or gust that covers a
        batch is absorbed by that batch's own fit, but stands out against the window's."""
        a = np.vstack([w[1] for w in self._window])
        b = np.concatenate([w[2] for w in self._window])
        idx = np.concatenate([np.full(w[1].shape[0], k) for k, w in enumerate(self._window)])
        a2 = a[:, :2]
        e = b - a @ x
        try:
            res = outlier_treatment(
                a2, e, _ls_fit, self.settings.outlier_band_sigma, self.settings.outlier_passes
            )
            keep = res.mask
        except ValueError:
            keep = np.ones(e.size, dtype=bool)
        nb = len(self._window)
        g = np.zeros((nb, 2))
        m2 = np.zeros((nb, 2, 2))
        ak, ek, ik = a2[keep], e[keep], idx[keep]
        np.add.at(g, ik, ak * ek[:, None])
        np.add.at(m2, ik, ak[:, :, None] * ak[:, None, :])
        a3 = a[keep][:, :N_INPUTS]
        return g, m2, a3.T @ a3

    @staticmethod
    def _offset(g: np.ndarray, m2: np.ndarray) -> tuple[float, float]:
        """``(Δm, H'₂)``: mass offset of the summed scores and its eq. 20 entry (nan: singular)."""
        gs = g.sum(axis=0)
        ms = m2.sum(axis=0)
        try:
            inv = np.linalg.inv(ms)
        except np.linalg.LinAlgError:
            return math.nan, math.nan
        return float((inv @ gs)[1]), float(inv[1, 1])

    def _load_test(self, x: np.ndarray) -> str:
        """Innovation test of the recent window against the running solution ``x``.

        The residual ``e = B − A·x`` of the window's batches (the last ``LOAD_WINDOW``; armed,
        those since the standstill, up to ``LOAD_ARM_BATCHES``; their own band
        applied, the running band not; a robust band over the whole window) is regressed on
        ``[g·cos α, a_CAN]`` (the drag kept at the running value): the coefficient of ``a_CAN``
        is the window's mass offset ``Δm``. Its standard deviation is taken from the running
        solution's honest variance scaled by information, ``sd = σ(m̂)·√(H₂,win/H₂,run + 1)``
        (``H₂`` the eq. 20 entries of the window and of all accepted rows; the ``+ 1`` counts the
        running estimate's own error — conservative, and right when the window is held out).
        σ(m̂) is :meth:`mass_std`, long correlations included (the group estimate): with nearly
        noise-free sensors the kernel std alone is a few kg, and a window of low-excitation
        cruising that wind and grade move by 80 kg looked like a load change.
        A batch is a candidate when ``|Δm| > LOAD_Z·sd`` and ``|Δm| > LOAD_MIN_REL·m̂``;
        candidates are *held* out of the solver; ``LOAD_PERSIST`` consecutive candidates of one
        sign confirm the change: the change point inside the window is located (least-squares
        split of the batch scores) and the solver restarts on the batches after it. A single
        5 s batch carries too little mass information for this; a window of several does.
        Returns ``"restart"``, ``"hold"`` or ``"ok"``.
        """
        if len(self._window) < LOAD_WINDOW_MIN:
            return "ok"
        g, m2, m3 = self._window_scores(x)
        dm, _ = self._offset(g, m2)
        run_std = self._test_std()
        if self._armed > 0:  # the std at the stop: batches of a new load inflate the running one
            run_std = min(run_std, self._ref_std)
        try:
            h2_win = float(np.linalg.inv(m3)[MASS_INDEX, MASS_INDEX])
            m_run = self.stats.M[:N_INPUTS, :N_INPUTS]
            h2_run = float(np.linalg.inv(m_run)[MASS_INDEX, MASS_INDEX])
        except np.linalg.LinAlgError:
            return "ok"
        if not (
            math.isfinite(dm)
            and math.isfinite(run_std)
            and math.isfinite(h2_win)
            and h2_win > 0
            and h2_run > 0
        ):
            self._alarm = 0
            return "ok"
        sd = run_std * math.sqrt(h2_win / h2_run + 1.0)
        m_abs = abs(float(x[MASS_INDEX]))
        cand = abs(dm) > LOAD_Z * sd and abs(dm) > LOAD_MIN_REL * m_abs
        if cand and len(self._window) > LOAD_TRIM + 2:
            # a load change moves every later batch; a curve or gust moves one or two: the
            # offset must survive dropping the LOAD_TRIM batches that pull it most
            try:
                inv2 = np.linalg.inv(m2.sum(axis=0))
            except np.linalg.LinAlgError:
                inv2 = None
            if inv2 is not None:
                pull = (g @ inv2.T)[:, 1] * math.copysign(1.0, dm)
                keep = np.argsort(pull)[: len(self._window) - LOAD_TRIM]
                dm_t, h2_t = self._offset(g[keep], m2[keep])
                scale = math.sqrt(h2_t / h2_win) if h2_t > 0 and h2_win > 0 else math.inf
                cand = (
                    math.isfinite(dm_t)
                    and dm_t * dm > 0
                    and abs(dm_t) > LOAD_Z_TRIM * sd * max(scale, 1.0)
                    and abs(dm_t) > LOAD_MIN_REL * m_abs
                )
        if not cand:
            self._alarm = 0
            return "ok"
        sign = math.copysign(1.0, dm)
        self._alarm = self._alarm + 1 if sign == self._alarm_sign else 1
        self._alarm_sign = sign
        if self._alarm < (LOAD_PERSIST if self._armed > 0 else LOAD_PERSIST_MOVING):
            return "hold"
        self._restart_from_window(g, m2)
        return "restart"

    def _restart_from_window(self, g: np.ndarray, m2: np.ndarray) -> None:
        """Restart the solver on the window's batches after the change point, leaving out
        those that began before the latest standstill (batches are cut by row count, so the
        one across the stop holds rows of both loads) while at least ``RESTART_MIN_SEED`` stay."""
        # change point: the split maximising the explained score g_postᵀ·M_post⁻¹·g_post
        best, split = -math.inf, len(self._window) - 1
        for j in range(len(self._window)):
            gp = g[j:].sum(axis=0)
            try:
                gain = float(gp @ np.linalg.solve(m2[j:].sum(axis=0), gp))
            except np.linalg.LinAlgError:
                continue
            if gain > best:
                best, split = gain, j
        seed = self._window[split:]
        after = [w for w in seed if w[0][0] > self._last_stop]
        if len(after) >= RESTART_MIN_SEED:
            seed = after
        self.counters["load_changes"] += 1
        env = self._environment()
        wind = self._wind_used
        self._restart()
        if env is not None:  # and the wind model stays in use if it was (its prior holds it)
            self._env, self._env_cov = env
            self._wind_used = wind and any(j in self._env for j in self._wind_cols)
        self._load_change = True
        self._valid = False
        for t, a, b in seed:
            self._feed(a, b, t)
        self._refresh()

    def _accept(self, a: np.ndarray, b: np.ndarray, t: np.ndarray) -> None:
        """Load-change test, running band, then the incremental update; refresh the estimate."""
        sol = self._solution()
        ready = sol is not None and self.updates >= max(self.settings.min_updates, 2)
        if not ready or sol is None:
            self._feed(a, b, t)
            self._refresh()
            return
        x = self._band_solution(sol[0])
        self._armed = max(0, self._armed - 1)
        if self.settings.load_change and self._load_testable():
            self._window.append((t, a, b))
            limit = LOAD_ARM_BATCHES if self._armed > 0 else LOAD_WINDOW
            if len(self._window) > limit:
                del self._window[: len(self._window) - limit]
            verdict = self._load_test(x)
            if verdict == "restart":
                return
            if verdict == "hold":
                self._held.append((t, a, b))
                return
            for th, ah, bh in self._held:  # not confirmed: they were ordinary batches
                self._feed_banded(ah, bh, th, x)
            self._held = []
        self._feed_banded(a, b, t, x)
        self._refresh()

    def _arm(self, stop_t: float, fresh: bool) -> None:
        """A standstill (or a restore) at data time ``stop_t`` arms the load-change test for
        ``LOAD_ARM_BATCHES`` batches, against the mass std of now; ``fresh`` (not armed by an
        earlier stop still): the test's window starts empty, so it holds the batches since."""
        if fresh and not self._held:
            self._window = []
        self._armed = LOAD_ARM_BATCHES
        self._last_stop = stop_t
        self._ref_std = self._test_std()

    def _test_std(self) -> float:
        """The running mass std the load-change test compares a window with: :meth:`mass_std`
        of the model without the torque offset, whose solution the test uses
        (:meth:`_band_solution`); the offset's uncertainty made it too wide to see +300 kg on
        urban drives."""
        return math.sqrt(self._model_var(self._wind_used, self._overrun, True, torque=False))

    def _enough_batches(self) -> bool:
        """As many batches as VALID needs: ``min_updates`` and ``VALID_MIN_BATCHES``, the latter
        also as effective clusters (with fewer, the std is too small)."""
        return (
            self.updates >= max(self.settings.min_updates, VALID_MIN_BATCHES)
            and self.stats.effective_clusters >= VALID_MIN_BATCHES
        )

    def _load_testable(self) -> bool:
        """Whether there is a mass to test a change against: VALID since the (re)start, or
        :meth:`_enough_batches`. With fewer, the running std is too small (it is what makes
        VALID wait), and an early fit that is still wrong looked like a change."""
        return self._established or self._enough_batches()

    def _band_solution(self, x: np.ndarray) -> np.ndarray:
        """The solution the load-change test and the running band compare batches with: with
        extra columns (the wind model, the torque offset) the model's own 3 fitted to the same
        rows, the others 0. The wind's unknowns are poorly determined until the heading has
        varied, and that solution extrapolated to a new heading would make ordinary batches
        look like outliers or a load change; the test keeps its behaviour without the wind
        model. The torque offset is as poorly determined on a drive in one or two gears (its
        column is nearly the constant one there): it took up the new load's rolling resistance,
        and a +300 kg change on the highway went unflagged."""
        if not self._wind_cols and self.torque_column is None:
            return x
        base = self._base_solution()
        return x if base is None else base[0]

    def _feed_banded(self, a: np.ndarray, b: np.ndarray, t: np.ndarray, x: np.ndarray) -> None:
        """Second, running band: drop rows far from the *running* solution, then feed the rest.

        The batch's own band (eq. 19) cannot see a force the model lacks that covers the whole
        batch (a long curve, a steady head wind): the batch fit absorbs it. Once the solver has
        converged somewhat, rows whose residual against the running solution exceeds
        ``RUN_BAND_SIGMA`` robust σ (the median over recent batches of ``1.4826·median|e|``,
        centred on 0, not on the batch) are removed; a batch keeping fewer than
        ``MIN_KEPT_FRACTION`` of its rows is rejected. Load changes are tested *before* this band.
        """
        e = b - a @ x
        sig_b = MAD_TO_SIGMA * float(np.median(np.abs(e)))
        if len(self._sig_hist) >= LOAD_HISTORY_MIN:
            sig = float(np.median(self._sig_hist))
            keep = np.abs(e) <= RUN_BAND_SIGMA * sig
            n_keep = int(keep.sum())
            self.counters["rows_outliers"] += int(a.shape[0] - n_keep)
            if n_keep < max(MIN_KEPT_FRACTION * a.shape[0], self.n_inputs + 2):
                self.counters["batches_outliers"] += 1
                self._push_sig(sig_b)
                self._run_rejects += 1
                need = RUN_REJECT_RESTART if self._armed > 0 else RUN_REJECT_RESTART_MOVING
                testing = self.settings.load_change and self._load_testable()
                if testing and self._run_rejects >= need:
                    # the data no longer fit the running solution: a change the window test
                    # could not confirm (too little excitation); restart rather than stall
                    g, m2, _ = self._window_scores(x)
                    self._restart_from_window(g, m2)
                return
            a, b, t = a[keep], b[keep], t[keep]
        self._run_rejects = 0
        self._push_sig(sig_b)
        self._feed(a, b, t)

    def _push_sig(self, s: float) -> None:
        if math.isfinite(s) and s > 0:
            self._sig_hist.append(s)
            if len(self._sig_hist) > LOAD_HISTORY:
                del self._sig_hist[: len(self._sig_hist) - LOAD_HISTORY]

    # -- output -------------------------------------------------------------------------------
    def mass_std(self, groups: bool = True) -> float:
        """Honest 1-σ mass std: the larger of batch-means sandwich and classical; inf if none."""
        return math.sqrt(self._model_var(self._wind_used, self._overrun, groups))

    def _refresh(self) -> None:
        """Recompute mass, std and status after an accepted batch (state changes live here)."""
        self._choose_model()
        self._choose_overrun()
        sol = self._solution()
        if sol is not None and self.overrun_column is not None:
            self._xo_value = float(sol[0][self.overrun_column])
        if sol is None or not math.isfinite(float(sol[0][MASS_INDEX])):
            self._status = Status.LOAD_CHANGE if self._load_change else Status.NO_DATA
            return
        var = self._model_var(self._wind_used, self._overrun)
        x = self._model_x(self._wind_used, self._overrun)
        assert x is not None
        m, var = self._average_overrun(float(x[MASS_INDEX]), var)
        m, var = self._average_torque(m, var)
        std = min(math.sqrt(var), self._range_std())
        if m < self.mass_min_kg or m > self.mass_max_kg:
            self._mass = min(max(m, self.mass_min_kg), self.mass_max_kg)
            self._std = std
            self._status = Status.OUT_OF_RANGE
            self._valid = False
            return
        rel = std / m
        limit = self.settings.valid_rel_std * (VALID_HYSTERESIS if self._valid else 1.0)
        self._valid = self._enough_batches() and rel <= limit
        if self._valid:
            self._load_change = False
            self._established = True
            self._status = Status.VALID
        elif self._load_change:
            self._status = Status.LOAD_CHANGE
        else:
            self._status = Status.CONVERGING
        self._mass = m
        self._std = std

    def estimate(self, t: float) -> Estimate:
        """The current estimate stamped ``t``; never raises."""
        return Estimate(
            t=float(t),
            mass_kg=float(self._mass),
            mass_std_kg=float(self._std),
            status=self._status,
            updates=int(self.updates),
        )

    @property
    def solution(self) -> np.ndarray | None:
        """Current ``X = [m·f_r, m, c_x]`` or None."""
        sol = self._solution()
        return None if sol is None else sol[0].copy()

    # -- state --------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON state (versioned): solver, covariance sums, buffer, load-change memory."""

        def rows(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> dict[str, Any]:
            return {"t": t.tolist(), "A": a.tolist(), "B": b.tolist()}

        return {
            "type": "MassEstimator",
            "version": STATE_VERSION,
            "method": self.method,
            "noise_std_config": list(self.noise_std_config),
            "noise_std": list(self.noise_std),
            "forgetting": self.settings.forgetting,
            "batch_rows": self.batch_rows,
            "solver": self.solver.to_dict(),
            "stats": self.stats.to_dict(),
            "buffer": rows(self._buf_a, self._buf_b, self._buf_t),
            "need": self._need,
            "updates": self.updates,
            "sig_hist": list(self._sig_hist),
            "window": [rows(a, b, t) for t, a, b in self._window],
            "held": [rows(a, b, t) for t, a, b in self._held],
            "alarm": self._alarm,
            "alarm_sign": self._alarm_sign,
            "run_rejects": self._run_rejects,
            "stop_t": self._stop_t if math.isfinite(self._stop_t) else None,
            "load_change": self._load_change,
            "valid": self._valid,
            "established": self._established,
            "wind_used": self._wind_used,
            "env": None
            if self._env is None or self._env_cov is None
            else {
                "x": {str(j): v for j, v in self._env.items()},
                "cov": self._env_cov.tolist(),
            },
            "overrun": self._overrun,
            "xo_value": self._xo_value,
            "status": self._status.name,
            "mass_kg": self._mass,
            "mass_std_kg": self._std,
            "counters": dict(self.counters),
        }

    @classmethod
    def from_dict(
        cls,
        d: dict[str, Any],
        settings: EstimatorSettings,
        *,
        mass_min_kg: float,
        mass_max_kg: float,
        noise_std: Sequence[float] | None = None,
        mass_prior_kg: float | None = None,
        rows_hz: float = 10.0,
        overrun_column: int | None = None,
        overrun_alt: float = 0.0,
        torque_column: int | None = None,
        torque_prior_nm: float = 0.0,
    ) -> MassEstimator:
        """Restore :meth:`to_dict` state; ``ValueError`` if it does not fit these settings."""
        obj = cls(
            settings,
            mass_min_kg=mass_min_kg,
            mass_max_kg=mass_max_kg,
            noise_std=noise_std,
            mass_prior_kg=mass_prior_kg,
            rows_hz=rows_hz,
            overrun_column=overrun_column,
            overrun_alt=overrun_alt,
            torque_column=torque_column,
            torque_prior_nm=torque_prior_nm,
        )
        if not isinstance(d, dict) or d.get("type") != "MassEstimator":
            raise ValueError("not a MassEstimator state")
        if d.get("version") != STATE_VERSION:
            raise ValueError(f"estimator state version {d.get('version')!r} != {STATE_VERSION}")
        if d.get("method") != cls.method:
            raise ValueError(f"estimator state is for method {d.get('method')!r}, not {cls.method}")
        try:
            if [float(v) for v in d["noise_std_config"]] != list(obj.noise_std_config):
                raise ValueError("estimator state was made with other noise_std")
            obj.noise_std = tuple(float(v) for v in d["noise_std"])
            if len(obj.noise_std) != obj.n_inputs + 1:
                raise ValueError("estimator state has a bad noise_std")
            if float(d["forgetting"]) != float(settings.forgetting):
                raise ValueError("estimator state was made with another forgetting factor")
            if int(d["batch_rows"]) != obj.batch_rows:
                raise ValueError("estimator state was made with another batch length")
            obj.solver = obj._solver_from_dict(d["solver"])
            obj.stats = ScoreStats.from_dict(d["stats"])
            buf = d["buffer"]
            obj._buf_t = np.array(buf["t"], dtype=float).reshape(-1)
            obj._buf_a = np.array(buf["A"], dtype=float).reshape(-1, obj.n_inputs)
            obj._buf_b = np.array(buf["B"], dtype=float).reshape(-1)
            obj._need = int(d["need"])
            obj.updates = int(d["updates"])
            obj._sig_hist = [float(z) for z in d["sig_hist"]]
            obj._window = [_unrows(w, obj.n_inputs) for w in d["window"]]
            obj._held = [_unrows(w, obj.n_inputs) for w in d["held"]]
            obj._alarm = int(d["alarm"])
            obj._alarm_sign = float(d["alarm_sign"])
            obj._run_rejects = int(d["run_rejects"])
            obj._stop_t = -math.inf if d["stop_t"] is None else float(d["stop_t"])
            obj._load_change = bool(d["load_change"])
            obj._valid = bool(d["valid"])
            obj._established = bool(d.get("established", obj._valid))
            obj._wind_used = bool(d.get("wind_used", False))
            env = d.get("env")
            if env is not None:
                obj._env = {int(j): float(v) for j, v in env["x"].items()}
                n = obj.n_inputs
                obj._env_cov = np.array(env["cov"], dtype=float).reshape(n, n)
                if not all(0 <= j < n for j in obj._env):
                    raise ValueError("estimator state holds an unknown column")
            obj._overrun = str(d["overrun"])
            if obj._overrun not in OVERRUN_MODELS:
                raise ValueError(f"estimator state has an unknown overrun model {obj._overrun!r}")
            obj._xo_value = float(d["xo_value"])
            obj._status = Status[d["status"]]
            obj._mass = float(d["mass_kg"])
            obj._std = float(d["mass_std_kg"])
            obj.counters.update({k: int(v) for k, v in d["counters"].items()})
        except (KeyError, TypeError, IndexError) as e:
            raise ValueError(f"incomplete estimator state: {e!r}") from None
        if obj._status in (Status.STALE, Status.FAULT):
            obj._status = Status.CONVERGING
        # parked in between: the load may have changed, a standstill after the buffered rows,
        # and the wind the rows carry is another day's
        obj._arm(float(obj._buf_t[-1]) if obj._buf_t.size else -math.inf, fresh=True)
        obj._weather_known = False
        return obj

    def _solver_from_dict(self, d: dict[str, Any]) -> IncrementalTLS | RecursiveLS:
        s = IncrementalTLS.from_dict(d)
        if s.forgetting != self.settings.forgetting or s.cols.exact != self.exact_columns:
            raise ValueError("solver state does not match the settings")
        return s


class RlsMassEstimator(MassEstimator):
    """The baseline: the same pipeline (buffer, outlier band, excitation, load change, sandwich
    covariance) with ordinary least squares — batch LS for the outlier fits and recursive LS with
    forgetting (:class:`canmass.core.rls.RecursiveLS`) as the solver. ``noise_std`` is accepted
    for interface compatibility and ignored (LS is scale invariant and assumes exact inputs)."""

    method = "rls"

    def _new_solver(self) -> IncrementalTLS | RecursiveLS:
        return RecursiveLS(self.n_inputs, self.settings.forgetting)

    def _fit(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return _ls_fit(a, b)

    def _full_solution(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        solver = self.solver
        x = solver.solution
        cov = solver.covariance
        if x is None or cov is None:
            return None
        return x, cov, np.zeros((self.n_inputs, self.n_inputs))

    def _sub_solution(
        self, keep: list[int], fixed: dict[int, float]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        solver = self.solver
        assert isinstance(solver, RecursiveLS)
        r = solver.sub_result(keep, fixed)
        if r is None:
            return None
        return r[0], r[1], np.zeros((len(keep), len(keep)))

    def _solver_from_dict(self, d: dict[str, Any]) -> IncrementalTLS | RecursiveLS:
        s = RecursiveLS.from_dict(d)
        if s.forgetting != self.settings.forgetting:
            raise ValueError("solver state does not match the settings")
        return s


# --------------------------------------------------------------------------------------------
# construction from a config


def default_noise_std(cfg: Config) -> tuple[float, ...]:
    """Filtered noise stds of the columns of ``[A B]`` from a config: the configured raw stds
    through the configured filter (:func:`canmass.core.noise.column_noise_std`); the pipeline's
    own starting values also count each signal's hold from its message's DBC cycle time."""
    from canmass.core import filter as lowpass
    from canmass.core.noise import column_noise_std

    gains = lowpass.noise_gains(lowpass.design(cfg.filter, cfg.rate_hz), cfg.rate_hz)
    return tuple(column_noise_std(cfg, gains))  # type: ignore[return-value]


def make_estimator(
    cfg: Config, noise_std: Sequence[float] | None = None, method: str | None = None
) -> MassEstimator | RlsMassEstimator:
    """Build the estimator named by ``method`` (or ``cfg.estimator.method``): ``tls`` or ``rls``.

    ``noise_std``: filtered noise std per column of ``[A B]``; None derives it from the config
    (:func:`default_noise_std`). Raises ``ValueError`` for an unknown method.
    """
    name = (method or cfg.estimator.method).lower()
    classes: dict[str, type[MassEstimator]] = {"tls": MassEstimator, "rls": RlsMassEstimator}
    if name not in classes:
        raise ValueError(f"unknown estimator method {name!r}; choose tls or rls")
    std = tuple(noise_std) if noise_std is not None else default_noise_std(cfg)
    return classes[name](
        cfg.estimator,
        mass_min_kg=cfg.vehicle.mass_min_kg,
        mass_max_kg=cfg.vehicle.mass_max_kg,
        noise_std=std,
        mass_prior_kg=cfg.vehicle.mass_prior_kg,
        rows_hz=cfg.rows_hz,
        **extra_column_settings(cfg, len(std) - 1),
    )


def extra_column_settings(cfg: Config, n_inputs: int) -> dict[str, Any]:
    """The estimator's arguments for the exact extra columns of ``cfg`` with ``n_inputs``
    columns: the overrun column (:func:`canmass.core.regress.overrun_column`) and ``1/η − η``,
    the torque offset's column (:func:`canmass.core.regress.torque_offset_column`) and its
    prior std; a column only where the config has it and the columns are all of the config's
    (noise stds naming fewer columns: none)."""
    full = n_inputs == N_MODEL_COLUMNS + len(extra_channels(cfg))
    xo = overrun_column(cfg)
    xt = torque_offset_column(cfg)
    eta = cfg.vehicle.drivetrain_efficiency
    return {
        "overrun_column": xo if full else None,
        "overrun_alt": 1.0 / eta - eta,
        "torque_column": xt if full else None,
        "torque_prior_nm": cfg.estimator.torque_offset_prior_nm,
    }
