"""Incremental TLS (eq. 5–10): equals batch for any split, forgetting, state round trip."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from canmass.tls import IncrementalTLS, tls, tls_solve

G = 9.80665
STD = (0.0, 0.05, 3.0, 40.0)


def _noisy(seed: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    true = np.column_stack(
        [G * np.cos(rng.uniform(-0.05, 0.05, m)), rng.normal(0, 0.4, m), rng.uniform(100, 900, m)]
    )
    A = true + rng.standard_normal((m, 3)) * STD[:3]
    B = true @ [24.0, 2000.0, 0.3] + rng.normal(0, STD[3], m)
    return A, B


def _splits(m: int, cuts: list[int]) -> list[tuple[int, int]]:
    edges = sorted({0, m, *[c % (m + 1) for c in cuts]})
    return list(itertools.pairwise(edges))


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    m=st.integers(5, 400),
    cuts=st.lists(st.integers(0, 10_000), max_size=30),
    adapt=st.booleans(),
)
def test_incremental_equals_batch_for_any_split(seed, m, cuts, adapt) -> None:
    A, B = _noisy(seed, m)
    inc = IncrementalTLS(3, STD, (0,), adapt_output=adapt)
    for lo, hi in _splits(m, cuts):
        inc.update(A[lo:hi], B[lo:hi])
    assert inc.n_rows == m
    batch = tls_solve(A, B, STD, (0,), adapt_output=adapt)
    np.testing.assert_allclose(inc.solution, batch.x, rtol=1e-9)
    np.testing.assert_allclose(inc.covariance, batch.covariance, rtol=1e-7)
    assert inc.R.shape == (4, 4)  # the state never grows


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    m=st.integers(5, 300),
    cuts=st.lists(st.integers(0, 10_000), max_size=20),
    lam=st.floats(0.95, 0.99999),
)
def test_forgetting_equals_exponentially_weighted_batch(seed, m, cuts, lam) -> None:
    A, B = _noisy(seed, m)
    inc = IncrementalTLS(3, STD, (0,), forgetting=lam)
    for lo, hi in _splits(m, cuts):
        inc.update(A[lo:hi], B[lo:hi])
    w = lam ** (m - 1 - np.arange(m))
    np.testing.assert_allclose(inc.solution, tls_solve(A, B, STD, (0,), weights=w).x, rtol=1e-8)
    assert inc.weight == pytest.approx(w.sum(), rel=1e-12)


def test_forgetting_tracks_a_drifting_parameter() -> None:
    """f_r drifting by +50 % over the data: λ < 1 follows it, λ = 1 averages it."""
    rng = np.random.default_rng(7)
    m = 20_000
    fr = np.linspace(0.010, 0.015, m)
    true = np.column_stack([G * np.ones(m), rng.normal(0, 0.4, m), rng.uniform(100, 900, m)])
    B = 2000 * fr * true[:, 0] + 2000 * true[:, 1] + 0.3 * true[:, 2] + rng.normal(0, 20, m)
    A = true + rng.standard_normal((m, 3)) * [0, 0.01, 1.0]
    std = (0.0, 0.01, 1.0, 20.0)
    keep = IncrementalTLS(3, std, (0,))
    forget = IncrementalTLS(3, std, (0,), forgetting=0.999)
    for i in range(0, m, 50):
        keep.update(A[i : i + 50], B[i : i + 50])
        forget.update(A[i : i + 50], B[i : i + 50])
    # λ = 0.999 remembers ~1 000 rows: it follows m·f_r with a lag of about that many rows
    recent = 2000 * fr[m - 1 - 1000]
    assert abs(forget.solution[0] - recent) < 0.3
    assert abs(keep.solution[0] - 2000 * fr.mean()) < 0.3  # λ = 1 gives the average
    assert abs(keep.solution[0] - recent) > 4.0


def test_round_trip_gives_bit_identical_later_updates() -> None:
    A, B = _noisy(11, 600)
    a = IncrementalTLS(3, STD, (0,), forgetting=0.9995, adapt_output=True)
    a.update(A[:250], B[:250])
    b = IncrementalTLS.from_dict(json.loads(json.dumps(a.to_dict())))
    for lo in range(250, 600, 35):
        a.update(A[lo : lo + 35], B[lo : lo + 35])
        b.update(A[lo : lo + 35], B[lo : lo + 35])
        assert np.array_equal(a.R, b.R)
        assert np.array_equal(a.solution, b.solution)
    assert a.n_rows == b.n_rows == 600
    assert a.weight == b.weight


def test_from_dict_rejects_incompatible_state() -> None:
    d = IncrementalTLS(3, STD, (0,)).to_dict()
    with pytest.raises(ValueError, match="version"):
        IncrementalTLS.from_dict({**d, "version": 99})
    with pytest.raises(ValueError, match="not an IncrementalTLS"):
        IncrementalTLS.from_dict({"type": "RecursiveLS"})
    with pytest.raises(ValueError, match="bad factor"):
        IncrementalTLS.from_dict({**d, "R": [[1.0, 2.0]]})
    with pytest.raises(ValueError, match="incomplete"):
        IncrementalTLS.from_dict({k: v for k, v in d.items() if k != "R"})


def test_nan_row_is_rejected_naming_the_row_and_state_is_unchanged() -> None:
    A, B = _noisy(3, 100)
    inc = IncrementalTLS(3, STD, (0,))
    inc.update(A[:50], B[:50])
    before = inc.R.copy()
    A2 = A[50:].copy()
    A2[4, 2] = np.nan
    with pytest.raises(ValueError, match="row 4 is not finite"):
        inc.update(A2, B[50:])
    assert np.array_equal(inc.R, before)
    assert inc.n_rows == 50


def test_not_solvable_until_enough_rows() -> None:
    A, B = _noisy(5, 10)
    inc = IncrementalTLS(3, STD, (0,))
    assert inc.solution is None and inc.covariance is None
    inc.update(A[:3], B[:3])
    assert inc.solution is None
    with pytest.raises(ValueError, match="more rows than unknowns"):
        inc.result()
    inc.update(A[3:], B[3:])
    np.testing.assert_allclose(inc.solution, tls(A, B, STD, (0,)), rtol=1e-9)


def test_equation_error_adaptation_removes_tls_overcorrection() -> None:
    """An unmodelled force 5× the noise: plain scaled TLS over-corrects the mass (it believes the
    extra residual is regressor noise); with ``adapt_output`` κ → 1 and the bias goes away."""
    rng = np.random.default_rng(21)
    m = 20_000
    true = np.column_stack([G * np.ones(m), rng.normal(0, 0.3, m), rng.uniform(100, 900, m)])
    std = np.array([0.0, 0.02, 1.0, 10.0])
    A = true + rng.standard_normal((m, 3)) * std[:3]
    B = true @ [24.0, 2000.0, 0.3] + rng.normal(0, std[3], m) + rng.normal(0, 80.0, m)
    plain = tls_solve(A, B, std, (0,))
    adapted = tls_solve(A, B, std, (0,), adapt_output=True)
    assert plain.kappa > 3
    assert adapted.kappa == pytest.approx(1.0, abs=1e-3)
    assert abs(adapted.x[1] / 2000 - 1) < 0.005
    assert plain.x[1] / 2000 - 1 > 0.01


@pytest.mark.parametrize("adapt", [False, True])
def test_fast_solution_path_equals_full_result(adapt) -> None:
    A, B = _noisy(13, 500)
    A = A.copy()
    B = B + np.random.default_rng(1).normal(0, 150.0, 500)  # equation error for the adaptation
    inc = IncrementalTLS(3, STD, (0,), adapt_output=adapt)
    inc.update(A, B)
    fast = inc.solution
    np.testing.assert_allclose(fast, inc.result().x, rtol=1e-12)
