"""``output.dbc`` / ``output.frame_id``: a vehicle DBC without ``MassEstimate`` borrows it."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from canmass.config import ConfigError, default_dbc_path, load_config
from canmass.dbc import DbcError, load_config_dbc, load_dbc

ROOT = Path(__file__).resolve().parents[1]
RAV4 = ROOT / "config" / "examples" / "toyota_rav4.yaml"


def _config(tmp_path: Path, output: dict | None) -> Path:
    doc = yaml.safe_load(RAV4.read_text())
    doc["dbc"] = str((RAV4.parent / doc["dbc"]).resolve())
    if output is None:
        doc.pop("output", None)
    else:
        doc["output"] = output
    p = tmp_path / "car.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p


def test_without_output_dbc_the_vehicle_dbc_is_used_as_is(tmp_path: Path) -> None:
    cfg = load_config(_config(tmp_path, None))
    assert cfg.output.dbc is None and cfg.output.frame_id is None
    loaded = load_config_dbc(cfg)
    with pytest.raises(KeyError):
        loaded.db.get_message_by_name("MassEstimate")


def test_output_message_is_borrowed_from_the_bundled_dbc(tmp_path: Path) -> None:
    cfg = load_config(_config(tmp_path, {"dbc": "canmass"}))
    assert cfg.output.dbc == str(default_dbc_path())
    loaded = load_config_dbc(cfg)
    msg = loaded.db.get_message_by_frame_id(0x6A0)
    assert msg.name == "MassEstimate"
    assert {"Mass", "MassStd", "Status", "Counter"} <= {s.name for s in msg.signals}
    # the vehicle's own messages are still there and decode
    assert loaded.db.get_message_by_name("KINEMATICS").frame_id == 0x24
    data = msg.encode({"Mass": 1800, "MassStd": 50, "Status": 1, "Counter": 3})
    assert loaded.db.decode_message(0x6A0, data)["Mass"] == 1800


def test_output_dbc_path_is_relative_to_the_config(tmp_path: Path) -> None:
    (tmp_path / "out.dbc").write_bytes(default_dbc_path().read_bytes())
    cfg = load_config(_config(tmp_path, {"dbc": "out.dbc"}))
    assert cfg.output.dbc == str((tmp_path / "out.dbc").resolve())
    assert load_config_dbc(cfg).db.get_message_by_name("MassEstimate")


def test_frame_id_collision_is_a_clear_error_and_frame_id_moves_it(tmp_path: Path) -> None:
    speed_id = load_dbc(load_config(RAV4).dbc).db.get_message_by_name("SPEED").frame_id
    text = (
        default_dbc_path()
        .read_text()
        .replace("BO_ 1696 MassEstimate", f"BO_ {speed_id} MassEstimate")
    )
    assert f"BO_ {speed_id} MassEstimate" in text
    (tmp_path / "clash.dbc").write_text(text)
    with pytest.raises(DbcError) as exc:
        load_config_dbc(load_config(_config(tmp_path, {"dbc": "clash.dbc"})))
    assert "collides with SPEED" in str(exc.value) and "output.frame_id" in str(exc.value)
    cfg = load_config(_config(tmp_path, {"dbc": "clash.dbc", "frame_id": 0x6B1}))
    loaded = load_config_dbc(cfg)
    assert loaded.db.get_message_by_name("MassEstimate").frame_id == 0x6B1
    assert loaded.db.get_message_by_frame_id(speed_id).name == "SPEED"


def test_frame_id_alone_moves_the_vehicle_dbcs_own_output_message(tmp_path: Path) -> None:
    doc = yaml.safe_load((ROOT / "config" / "canmass.yaml").read_text())
    doc["dbc"] = str(ROOT / "dbc" / "canmass.dbc")
    doc["output"] = {"frame_id": 0x6A8}
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(doc))
    db = load_config_dbc(load_config(p)).db
    assert db.get_message_by_name("MassEstimate").frame_id == 0x6A8
    assert [m.name for m in db.messages].count("MassEstimate") == 1


def test_missing_output_message_and_bad_values(tmp_path: Path) -> None:
    cfg = load_config(
        _config(tmp_path, {"dbc": str(ROOT / "dbc" / "toyota_new_mc_pt_generated.dbc")})
    )
    with pytest.raises(DbcError, match="no message 'MassEstimate'"):
        load_config_dbc(cfg)
    for bad, key in (
        ({"dbc": 3}, "output.dbc"),
        ({"frame_id": "0x6A0"}, "output.frame_id"),
        ({"frame_id": 1 << 30}, "output.frame_id"),
    ):
        with pytest.raises(ConfigError) as exc:
            load_config(_config(tmp_path, bad))
        assert any(p.key == key for p in exc.value.problems), bad
