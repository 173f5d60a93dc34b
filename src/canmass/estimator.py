"""Re-export of :mod:`canmass.core.estimator` so that ``canmass.estimator.MassEstimator`` works."""

from canmass.core.estimator import (
    MassEstimator,
    RlsMassEstimator,
    ScoreStats,
    default_noise_std,
    make_estimator,
)

__all__ = ["MassEstimator", "RlsMassEstimator", "ScoreStats", "default_noise_std", "make_estimator"]
