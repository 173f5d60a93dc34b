"""Re-export of :mod:`canmass.core.tls` so that ``canmass.tls.tls`` works."""

from canmass.core.tls import (
    IncrementalTLS,
    TlsColumns,
    TlsSolution,
    solve_from_r,
    tls,
    tls_solve,
    validate_rows,
)

__all__ = [
    "IncrementalTLS",
    "TlsColumns",
    "TlsSolution",
    "solve_from_r",
    "tls",
    "tls_solve",
    "validate_rows",
]
