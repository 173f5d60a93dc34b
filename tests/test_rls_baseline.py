"""Recursive least squares baseline: equals batch LS, forgetting, state round trip."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from canmass.core.rls import RecursiveLS

G = 9.80665


def _rows(seed: int, m: int):
    rng = np.random.default_rng(seed)
    A = np.column_stack([G * np.ones(m), rng.normal(0, 0.4, m), rng.uniform(100, 900, m)])
    A = A + rng.standard_normal((m, 3)) * [0, 0.02, 1.0]
    B = A @ [24.0, 2000.0, 0.3] + rng.normal(0, 30.0, m)
    return A, B


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    m=st.integers(4, 300),
    cuts=st.lists(st.integers(0, 10_000), max_size=20),
    lam=st.sampled_from([1.0, 0.999, 0.99]),
)
def test_rls_equals_weighted_batch_ls_for_any_split(seed, m, cuts, lam) -> None:
    A, B = _rows(seed, m)
    rls = RecursiveLS(3, forgetting=lam)
    edges = sorted({0, m, *[c % (m + 1) for c in cuts]})
    for lo, hi in itertools.pairwise(edges):
        rls.update(A[lo:hi], B[lo:hi])
    w = np.sqrt(lam ** (m - 1 - np.arange(m)))
    ls = np.linalg.lstsq(A * w[:, None], B * w, rcond=None)[0]
    np.testing.assert_allclose(rls.solution, ls, rtol=1e-7)
    assert rls.n_rows == m


def test_rls_covariance_is_sigma2_p() -> None:
    A, B = _rows(1, 500)
    rls = RecursiveLS(3)
    rls.update(A, B)
    x = np.linalg.lstsq(A, B, rcond=None)[0]
    s2 = np.sum((B - A @ x) ** 2) / (500 - 3)
    np.testing.assert_allclose(rls.covariance, s2 * np.linalg.inv(A.T @ A), rtol=1e-6)


def test_rls_round_trip_is_bit_identical() -> None:
    A, B = _rows(2, 400)
    a = RecursiveLS(3, forgetting=0.999)
    a.update(A[:100], B[:100])
    b = RecursiveLS.from_dict(json.loads(json.dumps(a.to_dict())))
    a.update(A[100:], B[100:])
    b.update(A[100:], B[100:])
    assert np.array_equal(a.solution, b.solution)
    assert np.array_equal(a.covariance, b.covariance)


def test_rls_rejects_bad_input_and_state() -> None:
    A, B = _rows(3, 20)
    A[5, 0] = np.inf
    with pytest.raises(ValueError, match="row 5"):
        RecursiveLS(3).update(A, B)
    with pytest.raises(ValueError, match="version"):
        RecursiveLS.from_dict({**RecursiveLS(3).to_dict(), "version": 0})
    with pytest.raises(ValueError):
        RecursiveLS(3, forgetting=0.0)


def test_rls_not_solvable_before_informative_rows() -> None:
    rls = RecursiveLS(3)
    assert rls.solution is None
    rls.update(np.tile([G, 0.1, 300.0], (10, 1)), np.full(10, 500.0))  # all rows identical
    assert rls.solution is None
