"""The road and the weather of a simulated drive: grade and bends over distance, wind over time.

All generators are deterministic functions of a ``numpy.random.Generator``. The road is sampled
every ``DS_M`` metres so the integration loop can look it up by ``int(s)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage, signal

DS_M = 1.0  #: road sampling step, m


@dataclass(frozen=True)
class Road:
    """Road geometry sampled every ``DS_M`` m from the start."""

    grade: np.ndarray  #: road angle α, rad (positive uphill)
    curvature: np.ndarray  #: 1/R, 1/m (positive: left bend)
    elevation_m: np.ndarray

    @property
    def length_m(self) -> float:
        return float(len(self.grade) - 1) * DS_M


def make_road(
    rng: np.random.Generator,
    length_m: float,
    *,
    grade_max: float = 0.06,
    grade_std: float = 0.035,
    bend_share: float = 0.25,
    r_min_m: float = 120.0,
    r_max_m: float = 900.0,
) -> Road:
    """A country road: smooth grades within ±``grade_max`` (tan α), bends of radius r_min..r_max."""
    n = int(length_m / DS_M) + 2
    # grade: a sum of hills with random wavelengths plus smoothed noise, squashed into the limit
    x = np.arange(n) * DS_M
    g = np.zeros(n)
    for _ in range(6):
        wavelength = rng.uniform(300.0, 3000.0)
        g += rng.normal() * np.sin(2 * np.pi * x / wavelength + rng.uniform(0, 2 * np.pi))
    noise = ndimage.gaussian_filter1d(rng.normal(size=n), sigma=60.0 / DS_M, mode="nearest")
    g += noise / max(float(np.std(noise)), 1e-12)
    g *= grade_std / max(float(np.std(g)), 1e-12)
    tan_a = grade_max * np.tanh(g / grade_max)
    grade = np.arctan(tan_a)
    elevation = np.concatenate(([0.0], np.cumsum(tan_a[:-1] * DS_M)))

    # bends: straights and constant-radius arcs joined by linear curvature ramps (clothoids)
    kappa = np.zeros(n)
    i = int(rng.uniform(100.0, 600.0) / DS_M)
    while i < n:
        arc = int(rng.uniform(40.0, 250.0) / DS_M)
        ramp = int(rng.uniform(20.0, 60.0) / DS_M)
        k = rng.choice([-1.0, 1.0]) / rng.uniform(r_min_m, r_max_m)
        shape = np.concatenate((np.linspace(0, 1, ramp), np.ones(arc), np.linspace(1, 0, ramp)))
        j = min(n, i + len(shape))
        kappa[i:j] = k * shape[: j - i]
        mean_straight = (arc + 2 * ramp) * (1.0 - bend_share) / max(bend_share, 1e-3)
        i = j + int(rng.uniform(0.3, 1.7) * mean_straight)
    return Road(grade=grade, curvature=kappa, elevation_m=elevation)


def curvature_ahead(road: Road, lookahead_m: float = 150.0) -> np.ndarray:
    """Largest |curvature| within the next ``lookahead_m`` (the driver slows down for it)."""
    w = max(1, int(lookahead_m / DS_M))
    k = np.abs(road.curvature)
    # maximum_filter1d centred; shift by w/2 so that each point sees [i, i + w]
    m = ndimage.maximum_filter1d(k, size=w + 1, origin=-(w // 2), mode="nearest")
    return m


def make_wind(
    rng: np.random.Generator,
    n: int,
    dt: float,
    *,
    steady_max_mps: float = 5.0,
    turbulence_intensity: float = 0.25,
    traffic_gust_std_mps: float = 0.4,
    gust_tau_s: float = 4.0,
    n_gusts_per_min: float = 1.0,
) -> tuple[np.ndarray, float, float]:
    """Wind speed and direction: a steady wind plus gusts.

    Returns (gust component along the road per sample, m/s; steady speed m/s; steady direction,
    rad). The along-road component of the steady wind depends on the heading and is added by the
    caller. Gusts: first-order (Ornstein-Uhlenbeck) turbulence whose standard deviation is the
    turbulence intensity times the steady wind plus a floor for the wake of other traffic, and a
    few discrete 1-cosine gusts of similar scale (2–8 s).
    """
    steady = float(rng.uniform(0.0, steady_max_mps))
    direction = float(rng.uniform(0.0, 2 * np.pi))
    std = traffic_gust_std_mps + turbulence_intensity * steady
    a = np.exp(-dt / gust_tau_s)
    white = rng.normal(size=n) * std * np.sqrt(1 - a * a)
    gust = signal.lfilter([1.0], [1.0, -a], white, zi=[a * std * rng.normal()])[0]
    n_gusts = rng.poisson(n_gusts_per_min * n * dt / 60.0)
    for _ in range(n_gusts):
        length = int(rng.uniform(2.0, 8.0) / dt)
        start = int(rng.integers(0, max(1, n - length)))
        amp = rng.normal(0.0, 2.0 * std)
        shape = 0.5 * (1 - np.cos(2 * np.pi * np.arange(length) / length))
        gust[start : start + length] += amp * shape[: n - start]
    return gust, steady, direction
