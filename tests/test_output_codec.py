"""The MassEstimate codec: every estimate encodes, within range, and decodes back."""

from __future__ import annotations

import math

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from canmass.core.types import Estimate, Status
from canmass.dbc import load_dbc
from canmass.shell.output import OutputCodec, OutputError
from daemon_fakes import config

DB = load_dbc(config().dbc).db
CODEC = OutputCodec.from_db(
    DB, "MassEstimate", mass_min_kg=1500.0, mass_max_kg=3200.0, mass_prior_kg=2100.0
)


def test_round_trip_in_range() -> None:
    frame, status = CODEC.encode(Estimate(5.0, 2038.3, 12.34, Status.VALID, 7), 21)
    assert frame.arbitration_id == 0x6A0 and frame.dlc == 6 and not frame.is_extended_id
    assert status is Status.VALID
    d = CODEC.decode(frame)
    assert d["mass_kg"] == pytest.approx(2038.3, abs=0.25)  # 0.5 kg per bit
    assert d["mass_std_kg"] == pytest.approx(12.34, abs=0.05)  # 0.1 kg per bit
    assert d["status"] == "VALID" and d["counter"] == 21 % 16


@given(
    mass=st.floats(allow_nan=True, allow_infinity=True),
    std=st.floats(allow_nan=True, allow_infinity=True),
    status=st.sampled_from(list(Status)),
    counter=st.integers(min_value=0, max_value=10**6),
)
@settings(max_examples=300, deadline=None)
def test_any_estimate_encodes_within_the_vehicle_range(
    mass: float, std: float, status: Status, counter: int
) -> None:
    frame, sent = CODEC.encode(Estimate(0.0, mass, std, status, 0), counter)
    d = CODEC.decode(frame)
    assert 1500.0 <= d["mass_kg"] <= 3200.0
    assert 0.0 <= d["mass_std_kg"] <= 6553.5
    assert d["counter"] == counter % 16
    assert d["status"] == sent.name
    usable = (Status.VALID, Status.CONVERGING, Status.LOAD_CHANGE)
    if math.isfinite(mass) and 1500.0 <= mass <= 3200.0:
        assert sent is status
        assert d["mass_kg"] == pytest.approx(mass, abs=0.25)
    elif status in usable:  # a usable status never goes out with a clamped or invented mass
        assert sent in (Status.OUT_OF_RANGE, Status.FAULT)
    else:
        assert sent is status


def test_nan_mass_publishes_the_prior_and_never_a_usable_status() -> None:
    frame, sent = CODEC.encode(Estimate(0.0, math.nan, math.nan, Status.VALID, 0), 0)
    assert sent is Status.FAULT
    d = CODEC.decode(frame)
    assert d["mass_kg"] == 2100.0 and d["mass_std_kg"] == 6553.5


def test_a_range_wider_than_the_signal_is_clamped_to_the_signal() -> None:
    wide = OutputCodec.from_db(DB, "MassEstimate", mass_min_kg=-100.0, mass_max_kg=1e6)
    d = wide.decode(wide.encode(Estimate(0.0, 1e9, 1.0, Status.VALID, 0), 0)[0])
    assert d["mass_kg"] == 32767.0  # the DBC's [0|32767]


def test_missing_message_or_mass_signal_is_an_output_error() -> None:
    with pytest.raises(OutputError, match="not in the DBC"):
        OutputCodec.from_db(DB, "NoSuchMessage", mass_min_kg=1, mass_max_kg=2)
    with pytest.raises(OutputError, match="no signal 'Mass'"):
        OutputCodec.from_db(DB, "Gearbox", mass_min_kg=1, mass_max_kg=2)


def test_minimal_output_message_without_std_and_counter() -> None:
    db = cantools.database.load_string(
        'VERSION ""\nBS_:\nBU_: X\nBO_ 2047 Out: 2 X\n SG_ Mass : 0|16@1+ (1,0) [0|65535] "kg" X\n',
        database_format="dbc",
    )
    codec = OutputCodec.from_db(db, "Out", mass_min_kg=500, mass_max_kg=5000)
    frame, _ = codec.encode(Estimate(0.0, 1234.4, 3.0, Status.VALID, 0), 9)
    assert codec.decode(frame) == {
        "t": 0.0,
        "mass_kg": 1234.0,
        "mass_std_kg": None,
        "status": None,
        "counter": None,
    }
    assert codec.counter_span() == 1
