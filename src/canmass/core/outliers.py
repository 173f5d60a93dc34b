"""The paper's outlier treatment (IV-D, eq. 16–19) and excitation test (eq. 20), made robust.

Cornering resistance, gusts and shift transients are real forces the longitudinal model (13) lacks;
they show as rows far from the fit of the others. The paper buffers rows (16), fits them with batch
TLS, computes the model error (17) and the model fit (18), keeps the rows inside a band (19) and
repeats while the fit is poor. Its band ``min(E)·d < E < max(E)·d`` is relative to the *extremes*
of the error, which the outliers themselves set, and the first fit is pulled by them; with a third
of the rows contaminated that loop can settle on a wrong fit.

Choice made here (the paper leaves the band open, "a subject for further investigation ... methods
from the field of robust fit"): the band is ``|E − median(E)| ≤ k·1.4826·MAD(E)`` (robust σ, ``k``
= ``outlier_band_sigma``), and each pass re-fits on the rows inside the band and re-classifies *all*
rows of the batch against the new fit (a concentration step as in least trimmed squares), so a row
wrongly dropped by a contaminated first fit comes back. The loop ends when the band no longer
changes or after ``outlier_passes`` passes. For a TLS fit the orthogonal distance of a row from the
fitted hyperplane (scaled coordinates) is ``E_s/√(1+‖y‖²)``, a fixed multiple of the model error, so
a band on ``E`` is the same as a band on orthogonal distances. The paper's eq. 18/19 are provided
as functions (the fit ``w`` is reported as a diagnostic).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = [
    "MAD_TO_SIGMA",
    "OutlierResult",
    "excitation_h",
    "model_error",
    "model_fit",
    "outlier_treatment",
    "paper_band",
    "relative_excitation",
    "robust_band",
    "robust_sigma",
]

MAD_TO_SIGMA = 1.482602218505602  #: σ = 1.4826·MAD for a normal distribution

Fit = Callable[[np.ndarray, np.ndarray], np.ndarray]


def model_error(A: np.ndarray, B: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Model error ``E = B − B̂ = B − A·X̂`` (eq. 17)."""
    return B - A @ x


def model_fit(E: np.ndarray, B: np.ndarray) -> float:
    """Model fit ``w = 100·(1 − ‖E‖/‖B − B̄‖)`` in percent (eq. 18); ``-inf`` for constant ``B``."""
    den = float(np.linalg.norm(B - np.mean(B)))
    if den == 0.0:
        return float("-inf")
    return 100.0 * (1.0 - float(np.linalg.norm(E)) / den)


def paper_band(E: np.ndarray, d: float) -> np.ndarray:
    """The paper's band ``g = E < max(E)·d AND E > min(E)·d`` with ``0 < d < 1`` (eq. 19)."""
    if not 0.0 < d < 1.0:
        raise ValueError(f"d must lie in (0, 1), got {d!r}")
    return (max(E.max(), 0.0) * d > E) & (min(E.min(), 0.0) * d < E)


def robust_sigma(E: np.ndarray) -> float:
    """Robust standard deviation ``1.4826·median(|E − median(E)|)``."""
    return MAD_TO_SIGMA * float(np.median(np.abs(E - np.median(E))))


def robust_band(E: np.ndarray, band_sigma: float) -> np.ndarray:
    """Robust replacement of eq. 19: ``|E − median(E)| ≤ band_sigma·robust σ``.

    The robust σ is floored at ``1e-9·rms(E)`` (plus a tiny absolute floor) so that exact data,
    whose MAD is zero up to rounding, keeps its rows.
    """
    center = float(np.median(E))
    dev = np.abs(E - center)
    sigma = MAD_TO_SIGMA * float(np.median(dev))
    floor = 1e-9 * float(np.sqrt(np.mean(E * E))) + 1e-300
    return dev <= band_sigma * max(sigma, floor)


@dataclass(frozen=True)
class OutlierResult:
    """Outcome of :func:`outlier_treatment` on one buffered batch."""

    mask: np.ndarray  #: rows kept (inside the band)
    x: np.ndarray  #: fit on the kept rows
    fit_w: float  #: model fit (eq. 18) of the kept rows, percent
    passes: int  #: band passes made
    converged: bool  #: the band stopped changing before ``max_passes``


def outlier_treatment(
    A: np.ndarray,
    B: np.ndarray,
    fit: Fit,
    band_sigma: float = 2.5,
    max_passes: int = 5,
) -> OutlierResult:
    """Iterated robust band (eq. 16–19) on a buffered batch ``Z = [A B]`` (eq. 16).

    ``fit(A, B) -> x`` is the batch estimator (batch TLS for the TLS estimator, LS for the RLS
    baseline). Raises ``ValueError`` when a fit fails (degenerate rows). With ``max_passes = 0`` no
    row is removed.
    """
    m = A.shape[0]
    mask = np.ones(m, dtype=bool)
    x = fit(A, B)
    passes = 0
    converged = max_passes == 0
    for _ in range(max_passes):
        E = model_error(A, B, x)
        new = robust_band(E, band_sigma)
        passes += 1
        if np.array_equal(new, mask):
            converged = True
            break
        mask = new
        x = fit(A[mask], B[mask])
    E = model_error(A[mask], B[mask], x)
    return OutlierResult(
        mask=mask, x=x, fit_w=model_fit(E, B[mask]), passes=passes, converged=converged
    )


def excitation_h(A: np.ndarray) -> np.ndarray:
    """``H = diag[(AᵀA)⁻¹]`` of the cleaned batch (eq. 20); ``inf`` entries if singular.

    ``H[1]`` belongs to the mass (column ``a_CAN``); the paper calls it ``H₂`` and notes
    ``H₂ ∼ σ²(m̂)`` (the mass variance is ``σ_e²·H₂`` for equation-error variance ``σ_e²``).
    """
    n = A.shape[1]
    g = A.T @ A
    try:
        if not np.all(np.isfinite(g)) or np.linalg.cond(g) > 1e14:
            return np.full(n, np.inf)
        return np.diag(np.linalg.inv(g)).copy()
    except np.linalg.LinAlgError:
        return np.full(n, np.inf)


def relative_excitation(
    A: np.ndarray, E: np.ndarray, mass_ref_kg: float, mass_index: int = 1
) -> float:
    """Scale-free form of the eq. 20 test quantity: ``√(H₂·σ̂_e²)/m_ref``.

    The paper compares ``H₂`` itself with a threshold ``𝔥₂`` (4·10⁻⁴ in its Fig. 5), but ``H₂`` has
    the unit (m/s²)⁻² and grows inversely with the number of rows, so the paper's number cannot be
    transferred to another batch length, unit system or vehicle. Multiplying by the batch's own
    equation-error variance ``σ̂_e² = ΣE²/(k − n)`` (model error ``E`` of the cleaned rows) turns it
    into the paper's own reading, ``H₂ ∼ σ²(m̂)``: the relative standard deviation of the mass this
    batch alone would give (white-noise approximation). A batch is informative when this is below
    ``excitation_max``. Returns ``inf`` for a batch without excitation.
    """
    h2 = float(excitation_h(A)[mass_index])
    if not np.isfinite(h2) or h2 <= 0 or mass_ref_kg <= 0:
        return float("inf")
    k = A.shape[0]
    n = A.shape[1]
    if k <= n:
        return float("inf")
    sigma_e = float(np.sqrt(np.sum(E * E) / (k - n)))
    return float(np.sqrt(h2) * sigma_e / mass_ref_kg)
