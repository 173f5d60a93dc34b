"""The drive simulator: it knows physics and the DBC, never the estimator.

``simulate(cfg, mass_kg=..., profile=..., ...)`` returns a ``SimResult`` with the CAN frames (as
they go into the log), the 1 kHz true state (``Drive``) and the truth record written by
``canmass simulate --truth``.
"""

from __future__ import annotations

from canmass.sim.canlog import T0, Frames, SimFrame, write_frames
from canmass.sim.physics import Drive, DriveSpec, Powertrain, simulate_drive
from canmass.sim.profiles import PROFILES, DriverProfile, get_profile
from canmass.sim.simulate import (
    SimResult,
    mass_at,
    parse_load_change,
    resolve_load_changes,
    simulate,
)

__all__ = [
    "PROFILES",
    "T0",
    "Drive",
    "DriveSpec",
    "DriverProfile",
    "Frames",
    "Powertrain",
    "SimFrame",
    "SimResult",
    "get_profile",
    "mass_at",
    "parse_load_change",
    "resolve_load_changes",
    "simulate",
    "simulate_drive",
    "write_frames",
]
