"""``canmass demo`` runs on the bundled defaults and writes a PNG and a convergence table."""

from __future__ import annotations

import builtins
from pathlib import Path

import pytest

from canmass.cli import main


def test_demo_writes_png_and_table(tmp_path: Path, capsys) -> None:
    pytest.importorskip("matplotlib")
    rc = main(["demo", "--out", str(tmp_path), "--duration", "60", "--seed", "2"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    png = tmp_path / "demo.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size > 20_000
    lines = out.strip().splitlines()
    assert "truth kg" in lines[0] and "±2σ" in lines[0]
    rows = [ln.split() for ln in lines[1:]]
    assert len(rows) >= 2
    assert all(r[4] == "2038" for r in rows)  # the truth column is the simulated mass
    assert "replay" in err and "Traceback" not in err


def test_demo_without_matplotlib_still_prints_the_table(tmp_path: Path, capsys, monkeypatch):
    real_import = builtins.__import__

    def no_mpl(name, *a, **k):
        if name == "matplotlib" or name.startswith("matplotlib."):
            raise ImportError("no matplotlib here")
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_mpl)
    rc = main(["demo", "--out", str(tmp_path), "--duration", "20", "--profile", "urban"])
    out, err = capsys.readouterr()
    assert rc == 0
    assert "truth kg" in out
    assert "matplotlib is not installed" in err
    assert not (tmp_path / "demo.png").exists()


def test_demo_bad_arguments(tmp_path: Path, capsys) -> None:
    assert main(["demo", "--out", str(tmp_path), "--duration", "0"]) == 2
    assert main(["demo", "--out", str(tmp_path), "--load-change", "nope"]) == 2
    err = capsys.readouterr().err
    assert "--duration" in err and "--load-change" in err and "Traceback" not in err
