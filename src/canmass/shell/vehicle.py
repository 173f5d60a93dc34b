"""Opening a vehicle description from files: the config, its DBC, and the core pipeline on them.

This is the file I/O that the pure core must not do; ``canmass replay``, ``canmass demo`` and the
tests use it, and the daemon does the same steps with its own error reporting.
"""

from __future__ import annotations

from typing import Any

from canmass.config import Config, load_config
from canmass.core.pipeline import Pipeline
from canmass.dbc import load_config_dbc


def open_pipeline(
    cfg_path: str | None, method: str | None = None, **kwargs: Any
) -> tuple[Config, Pipeline]:
    """Load the config (the bundled default when None) and its DBC; build the pipeline.

    The DBC is the vehicle's, with the output message borrowed as ``output.dbc`` says.
    Raises ``canmass.config.ConfigError`` (config or binding problems) or
    ``canmass.dbc.DbcError``.
    """
    cfg = load_config(cfg_path)
    loaded = load_config_dbc(cfg)
    return cfg, Pipeline(cfg, loaded.db, method=method, **kwargs)
