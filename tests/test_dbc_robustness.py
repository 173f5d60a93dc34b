"""DBC problems met in published files read as warnings or errors with file and line.

One small fixture per defect in ``tests/data/dbc/`` (each modelled on a real opendbc file), plus
opendbc's own files where the package is installed.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from canmass.dbc import DbcError, load_dbc, repair_dbc_text

DATA = Path(__file__).resolve().parent / "data" / "dbc"
ROOT = Path(__file__).resolve().parents[1]


def _line(path: Path, n: int) -> str:
    return path.read_text().split("\n")[n - 1]


def _warning_lines(warnings: list[str], path: Path) -> list[int]:
    """Line numbers of ``FILE:LINE: …`` warnings, checking they name ``path``."""
    out = []
    for w in warnings:
        m = re.match(rf"{re.escape(str(path))}:(\d+): warning: ", w)
        assert m, w
        out.append(int(m.group(1)))
    return out


def test_strict_overlap_loads_non_strict_with_a_warning_on_the_message_line() -> None:
    p = DATA / "overlap.dbc"
    d = load_dbc(p)
    assert {m.name for m in d.db.messages} == {"ENGINE", "SPEED"}
    assert len(d.warnings) == 1 and "strict=False" in d.warnings[0]
    assert "overlapping" in d.warnings[0]
    (ln,) = _warning_lines(d.warnings, p)
    assert _line(p, ln).startswith("BO_ 256 ENGINE:")


def test_clean_dbc_has_no_warnings() -> None:
    d = load_dbc(ROOT / "dbc" / "canmass.dbc")
    assert d.warnings == []
    assert d.db.get_message_by_name("MassEstimate").frame_id == 0x6A0


def test_honda_signal_comment_without_signal_name_is_dropped() -> None:
    p = DATA / "honda_cm_sg_without_signal.dbc"
    d = load_dbc(p)
    lines = _warning_lines(d.warnings, p)
    assert [_line(p, n).split('"')[0].strip() for n in lines] == ["CM_ SG_ 304", "CM_ SG_ 316"]
    assert all("no signal name; comment dropped" in w for w in d.warnings)
    msg = d.db.get_message_by_frame_id(304)
    # the proper comment after the dropped (two-line) one survives
    assert msg.get_signal_by_name("CAR_GAS").comment == "kept: a proper signal comment"


def test_val_and_sig_valtype_for_missing_signal_or_message_are_dropped() -> None:
    p = DATA / "val_missing_signal.dbc"
    d = load_dbc(p)
    lines = _warning_lines(d.warnings, p)
    assert [_line(p, n).split()[2] for n in lines] == [
        "ACM_VehicleHoldRequired",
        "GHOST",
        "GhostFloat",
    ]
    assert "signal the DBC does not define" in d.warnings[0]
    assert "message the DBC does not define" in d.warnings[1]
    assert d.warnings[2].endswith(
        "SIG_VALTYPE_ 352 GhostFloat names a signal the DBC does not define; dropped"
    )
    sig = d.db.get_message_by_frame_id(352).get_signal_by_name("ACM_Status")
    assert dict(sig.choices) == {0: "OFF", 1: "ON"}


def test_unflagged_29bit_id_becomes_extended_everywhere() -> None:
    p = DATA / "unflagged_29bit_id.dbc"
    d = load_dbc(p)
    (ln,) = _warning_lines(d.warnings, p)
    assert _line(p, ln).startswith("BO_ 316495015 CAMERA_04")
    assert "0x12DD54A7" in d.warnings[0]
    cam = d.db.get_message_by_name("CAMERA_04")
    assert cam.frame_id == 0x12DD54A7 and cam.is_extended_frame
    # the id was rewritten in the comment, attribute and value-table statements too
    assert cam.comment.startswith("camera status")
    assert cam.cycle_time == 100
    lane = cam.get_signal_by_name("LANE")
    assert lane.comment == "lane state"
    assert dict(lane.choices)[2] == "right"
    assert d.db.get_message_by_name("ALREADY_FLAGGED").is_extended_frame
    std = d.db.get_message_by_name("STANDARD")
    assert std.frame_id == 512 and not std.is_extended_frame
    # a frame of that id decodes
    assert cam.decode(bytes([2, 0, 0, 0, 0, 0, 0, 0]), decode_choices=False)["LANE"] == 2


def test_frame_id_wider_than_29_bits_is_an_error_on_its_line() -> None:
    p = DATA / "wide_frame_id.dbc"
    with pytest.raises(DbcError) as exc:
        load_dbc(p)
    e = exc.value
    assert e.file == str(p) and e.line is not None
    assert _line(p, e.line).startswith("BO_ 1075054137 ")
    assert "wider than 29 bits" in e.reason
    assert str(e).startswith(f"{p}:{e.line}: ")


def test_factor_written_dot_25_is_read_as_0_25() -> None:
    p = DATA / "leading_dot_factor.dbc"
    d = load_dbc(p)
    assert _warning_lines(d.warnings, p) == [11, 12]
    msg = d.db.get_message_by_name("EPS_STATUS")
    angle = msg.get_signal_by_name("STEER_ANGLE")
    assert angle.scale == 0.25 and angle.minimum == -0.5
    assert msg.get_signal_by_name("TORQUE").offset == -0.5


def test_comment_quirks_bare_message_comment_and_missing_semicolon() -> None:
    p = DATA / "comment_quirks.dbc"
    d = load_dbc(p)
    lines = _warning_lines(d.warnings, p)
    assert [_line(p, n).split('"')[0].strip() for n in lines] == ["CM_ 145", "CM_"]
    assert "lacks BO_" in d.warnings[0] and "';' added" in d.warnings[1]
    assert d.db.get_message_by_frame_id(145).comment.startswith("Contains signal")
    # the message after the unterminated comment is still there
    assert d.db.get_message_by_name("CLUSTER_F").frame_id == 1664


def test_names_starting_with_a_digit_are_prefixed_and_references_follow() -> None:
    p = DATA / "digit_names.dbc"
    d = load_dbc(p)
    assert any("'2017_5'" in w and "'_2017_5'" in w for w in d.warnings)
    radar = d.db.get_message_by_name("RADAR")
    counter = radar.get_signal_by_name("_0_COUNTER")
    assert counter.comment == "rolling counter"
    assert dict(counter.choices) == {0: "zero"}
    assert d.db.get_message_by_name("_2017_5").frame_id == 1275
    # the unterminated VAL_ for a message that does not exist is dropped, with its line
    (ln,) = [
        n for n, w in zip(_warning_lines(d.warnings, p), d.warnings, strict=True) if "1143" in w
    ]
    assert _line(p, ln).startswith("VAL_ 1143 ")


def test_syntax_error_is_a_dbc_error_with_file_line_and_column() -> None:
    p = DATA / "syntax_error.dbc"
    with pytest.raises(DbcError) as exc:
        load_dbc(p)
    e = exc.value
    assert e.line == 12 and "B : 8|8@1+" in _line(p, 12)
    assert "column 19" in e.reason
    assert "\n" not in str(e)


def test_missing_file_and_directory_are_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(DbcError, match="no such DBC file"):
        load_dbc(tmp_path / "nope.dbc")
    with pytest.raises(DbcError, match="no such DBC file"):
        load_dbc("opendbc:no_such_car")
    with pytest.raises(DbcError, match="is a directory"):
        load_dbc(tmp_path)


def test_repairs_keep_the_line_count() -> None:
    for p in sorted(DATA.glob("*.dbc")):
        text = p.read_text()
        repaired, _ = repair_dbc_text(text)
        assert repaired.count("\n") == text.count("\n"), p.name


def test_repairs_leave_a_valid_file_untouched() -> None:
    text = (ROOT / "dbc" / "canmass.dbc").read_text()
    assert repair_dbc_text(text) == (text, [])


def test_cp1252_text_loads(tmp_path: Path) -> None:
    text = (DATA / "overlap.dbc").read_text().replace('"Nm"', '"N·m"')
    p = tmp_path / "cp1252.dbc"
    p.write_bytes((text + 'CM_ BO_ 257 "Geschwindigkeit über Grund";\n').encode("cp1252"))
    d = load_dbc(p)
    assert d.db.get_message_by_frame_id(257).comment == "Geschwindigkeit über Grund"


# --------------------------------------------------------------------------------------------
# opendbc's published files (the pip package ships them)


@pytest.fixture
def opendbc():  # type: ignore[no-untyped-def]
    """The installed opendbc package (these tests skip without it)."""
    return pytest.importorskip("opendbc")


def test_honda_generated_dbc_warnings_point_into_the_include(opendbc) -> None:  # type: ignore[no-untyped-def]
    d = load_dbc("opendbc:honda_civic_touring_2016_can_generated")
    assert d.db.get_message_by_name("POWERTRAIN_DATA").frame_id == 0x17C
    honda = [w for w in d.warnings if "no signal name" in w]
    assert len(honda) == 2
    m = re.match(r"(.*_honda_common\.dbc):(\d+): ", honda[0])
    assert m, honda[0]
    assert _line(Path(m.group(1)), int(m.group(2))).startswith("CM_ SG_ 304 ")


@pytest.mark.parametrize(
    ("name", "expect"),
    [
        ("vw_mqb", "strict=False"),
        ("hyundai_kia_generic", "lacks BO_"),
        ("tesla_can", "VAL_ 568 UI_mapSpeedLimit"),
        ("vw_meb", "without the extended flag"),
        ("mazda_2017", "starts with a digit"),
        ("toyota_radar_dsu_tssp", "not ended by ';'"),
        ("ford_lincoln_base_pt", None),
        # composed by opendbc's own generator (an include produced by a generator script)
        ("chrysler_ram_dt_generated", "number written without a leading 0"),
    ],
)
def test_opendbc_files_load_with_the_expected_warning(
    opendbc,
    name: str,
    expect: str | None,  # type: ignore[no-untyped-def]
) -> None:
    d = load_dbc(f"opendbc:{name}")
    assert d.db.messages
    if expect is None:
        assert d.warnings == []
    else:
        assert any(expect in w for w in d.warnings), d.warnings
    for w in d.warnings:
        assert re.match(rf"opendbc:{name}:\d+: warning: ", w), w


def test_opendbc_29_bit_overflow_is_reported_with_its_line(opendbc) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(DbcError) as exc:
        load_dbc("opendbc:toyota_2017_ref_pt")
    assert exc.value.line is not None and "wider than 29 bits" in exc.value.reason


@pytest.mark.slow
def test_every_opendbc_file_loads_or_fails_with_a_line(opendbc) -> None:  # type: ignore[no-untyped-def]
    base = Path(opendbc.__file__).parent / "dbc"
    failed = {}
    for p in sorted(base.glob("*.dbc")):
        try:
            load_dbc(p)
        except DbcError as e:
            assert e.line is not None, str(e)
            failed[p.name] = e.reason
    assert set(failed) <= {"toyota_2017_ref_pt.dbc"}, failed


def test_range_written_0_0_dot_0_means_no_range() -> None:
    d = load_dbc(DATA / "zero_zero_range.dbc")
    msg = d.db.get_message_by_name("TCU_DCT13")
    for name in ("Clutch_Driving_Tq", "Cluster_Engine_RPM"):
        sig = msg.get_signal_by_name(name)
        assert (sig.minimum, sig.maximum) == (None, None), name
    ranged = msg.get_signal_by_name("Ranged")
    assert (ranged.minimum, ranged.maximum) == (0.0, 1.0)
    assert d.warnings == []
    data = msg.encode({"Clutch_Driving_Tq": 150, "Cluster_Engine_RPM": 0, "Ranged": 0})
    assert msg.decode(data)["Clutch_Driving_Tq"] == 150


def test_opendbc_reference_without_the_package_names_the_reference(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    import sys

    monkeypatch.setitem(sys.modules, "opendbc", None)  # import opendbc → ImportError
    with pytest.raises(DbcError) as exc:
        load_dbc("opendbc:vw_mqb")
    assert str(exc.value).startswith("opendbc:vw_mqb: the opendbc package is not installed")
