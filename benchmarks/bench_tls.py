"""Incremental TLS vs batch re-solve vs RLS, measured in the same run (helper "estimator"). Prints
µs per incremental update of 50 rows (update + solution) after N rows have been seen, and the
fastest batch re-solve of all N rows (economy SVD of the scaled [A B]; QR + the small mixed
LS–TLS solve, from the raw rows (``tls``) or from a stored, already scaled Z), for N = 3 600, 36
000, 360 000 (6 min, 1 h, 10 h of 10 Hz rows); the ratio batch/incremental (goal ≥ 100× at 36
000) and whether the incremental cost stays flat; then the incremental TLS cost per row vs one
RLS step per row. Also shown, not counted as "batch TLS": the normal-equation (Gram) shortcut,
which squares the condition number.

Run: ``.venv/bin/python benchmarks/bench_tls.py``. Timings are the best of several repeats;
ratios, not absolute numbers, are the result (the machine may be shared).
"""

from __future__ import annotations

import sys
import timeit

import numpy as np

from canmass.core.rls import RecursiveLS
from canmass.core.tls import IncrementalTLS, TlsColumns, _qr_r, solve_from_r, tls

G = 9.80665
STD = (0.0, 0.007, 0.4, 8.0)
SIZES = (3_600, 36_000, 360_000)
BATCH = 50


def rows(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    true = np.column_stack([G * np.ones(n), rng.normal(0, 0.4, n), rng.uniform(100, 900, n)])
    A = true + rng.standard_normal((n, 3)) * STD[:3]
    B = true @ [24.0, 2000.0, 0.3] + rng.normal(0, STD[3], n)
    return A, B


def best_us(fn, number: int, repeat: int = 5) -> float:
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6


def batch_svd(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Economy SVD of the scaled [A B] (plain noise-scaled TLS, eq. 2–4; exact column ignored)."""
    cols = TlsColumns.make(3, STD, (0,))
    z = cols.scaled(A, B)
    _, _, vt = np.linalg.svd(z, full_matrices=False)
    v = vt[-1]
    return -v[:-1] / v[-1]


def batch_qr(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """QR of the scaled [A B] + the mixed LS–TLS solve from R (what ``tls`` does)."""
    return tls(A, B, STD, (0,))


def batch_stored_qr(zs: np.ndarray) -> np.ndarray:
    """Re-solve from a stored, already scaled Z (Fortran order): LAPACK QR + small solve."""
    cols = TlsColumns.make(3, STD, (0,))
    return solve_from_r(_qr_r(zs, 4), cols, float(zs.shape[0])).x


def batch_gram(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Normal-equation shortcut: Cholesky of Z_sᵀZ_s, then the same small solve (less accurate)."""
    cols = TlsColumns.make(3, STD, (0,))
    z = cols.scaled(A, B)
    r = np.linalg.cholesky(z.T @ z).T
    return solve_from_r(r, cols, float(z.shape[0])).x


def main() -> int:
    A, B = rows(max(SIZES) + 200 * BATCH)
    print("canmass bench_tls: incremental TLS update of 50 rows vs batch re-solve of all rows")
    print(f"numpy {np.__version__}, python {sys.version.split()[0]}")
    print()
    head = (
        f"{'rows':>8} {'incr µs/50':>11} {'SVD µs':>10} {'QR+TLS µs':>10} {'storedQR':>9} "
        f"{'fastest':>8} "
        f"{'ratio':>8} {'Gram µs':>9} {'ratio':>7}"
    )
    print(head)
    print("-" * len(head))
    incr = {}
    ok = True
    for n in SIZES:
        inc = IncrementalTLS(3, STD, (0,))
        for i in range(0, n, 3600):
            inc.update(A[i : min(i + 3600, n)], B[i : min(i + 3600, n)])
        state = inc.to_dict()
        k = [n]

        def step(inc=inc, k=k, n=n) -> None:
            i = k[0]
            inc.update(A[i : i + BATCH], B[i : i + BATCH])
            inc.solution  # noqa: B018  (the update includes getting the new solution)
            k[0] = i + BATCH if i + 2 * BATCH < len(B) else n

        t_inc = best_us(step, number=200)
        inc = IncrementalTLS.from_dict(state)
        np.testing.assert_allclose(inc.solution, tls(A[:n], B[:n], STD, (0,)), rtol=1e-9)
        reps = 3 if n >= 360_000 else 5
        num = 1 if n >= 36_000 else 5
        t_svd = best_us(lambda n=n: batch_svd(A[:n], B[:n]), number=num, repeat=reps)
        t_qr = best_us(lambda n=n: batch_qr(A[:n], B[:n]), number=num, repeat=reps)
        t_gram = best_us(lambda n=n: batch_gram(A[:n], B[:n]), number=num, repeat=reps)
        zs = np.asfortranarray(TlsColumns.make(3, STD, (0,)).scaled(A[:n], B[:n]))
        np.testing.assert_allclose(batch_stored_qr(zs), inc.solution, rtol=1e-9)
        t_sq = best_us(lambda zs=zs: batch_stored_qr(zs), number=num, repeat=reps)
        times = {"SVD": t_svd, "QR+TLS": t_qr, "storedQR": t_sq}
        which = min(times, key=times.__getitem__)
        fastest = times[which]
        incr[n] = t_inc
        print(
            f"{n:>8} {t_inc:>11.1f} {t_svd:>10.0f} {t_qr:>10.0f} {t_sq:>9.0f} {which:>8} "
            f"{fastest / t_inc:>7.0f}× {t_gram:>9.0f} {t_gram / t_inc:>6.1f}×"
        )
        if n == 36_000 and fastest / t_inc < 100:
            ok = False
    flat = max(incr.values()) / min(incr.values())
    print()
    print(
        f"incremental cost, largest/smallest over {SIZES[0]}..{SIZES[-1]} rows: {flat:.2f}× "
        f"({'flat' if flat < 1.5 else 'NOT flat'})"
    )

    # per row: incremental TLS (update only, and update + solution) vs one RLS step
    inc = IncrementalTLS(3, STD, (0,))
    inc.update(A[:3600], B[:3600])
    rls = RecursiveLS(3)
    rls.update(A[:3600], B[:3600])
    k = [3600]

    def tls_update() -> None:
        i = k[0]
        inc.update(A[i : i + BATCH], B[i : i + BATCH])
        k[0] = i + BATCH if i + 2 * BATCH < 300_000 else 3600

    def tls_update_solve() -> None:
        tls_update()
        inc.solution  # noqa: B018

    def tls_one_row() -> None:
        i = k[0]
        inc.update(A[i : i + 1], B[i : i + 1])
        k[0] = i + 1 if i + 2 < 300_000 else 3600

    def rls_rows() -> None:
        i = k[0]
        rls.update(A[i : i + BATCH], B[i : i + BATCH])
        k[0] = i + BATCH if i + 2 * BATCH < 300_000 else 3600

    t_u = best_us(tls_update, number=500) / BATCH
    t_us = best_us(tls_update_solve, number=300) / BATCH
    t_1 = best_us(tls_one_row, number=2000)
    t_r = best_us(rls_rows, number=200) / BATCH
    print()
    print(f"{'per row':<44} {'µs/row':>8} {'vs RLS':>8}")
    print(f"{'RLS step (recursive LS, 50-row call)':<44} {t_r:>8.2f} {1.0:>7.2f}×")
    print(f"{'incremental TLS, 50-row update':<44} {t_u:>8.2f} {t_u / t_r:>7.2f}×")
    print(f"{'incremental TLS, 50-row update + solution':<44} {t_us:>8.2f} {t_us / t_r:>7.2f}×")
    print(f"{'incremental TLS, 1-row update (paper, eq. 5)':<44} {t_1:>8.2f} {t_1 / t_r:>7.2f}×")
    print()
    print(f"goal >= 100x at 36 000 rows: {'met' if ok else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
