"""Loading DBC files the way users meet them: strict where possible, clear errors where not.

``load_dbc(ref)`` accepts a path or ``opendbc:NAME`` (resolved from the installed ``opendbc``
package). A DBC that cantools rejects only for its strict checks (overlapping signals and the like)
is loaded with ``strict=False`` and a warning; one it cannot parse raises ``DbcError`` with the
file, the line and cantools' reason.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import cantools
import cantools.database


class DbcError(Exception):
    """A DBC cannot be used; ``str()`` reads ``FILE:LINE: reason``."""

    def __init__(self, file: str, line: int | None, reason: str) -> None:
        self.file = file
        self.line = line
        self.reason = reason
        where = f"{file}:{line}" if line else file
        super().__init__(f"{where}: {reason}")


@dataclass
class LoadedDbc:
    db: cantools.database.Database
    path: Path
    warnings: list[str] = field(default_factory=list)


def resolve(ref: str) -> Path:
    """Turn ``opendbc:NAME`` or a path into a file path (not checked for existence)."""
    if ref.startswith("opendbc:"):
        name = ref.split(":", 1)[1]
        if not name.endswith(".dbc"):
            name += ".dbc"
        try:
            import opendbc  # type: ignore[import-not-found]
        except ImportError:
            raise DbcError(
                ref, None, "the opendbc package is not installed (pip install 'canmass[opendbc]')"
            ) from None
        base = Path(opendbc.__file__).parent / "dbc"
        return base / name
    return Path(ref)


_LINE_RE = re.compile(r"line (\d+)")


def load_dbc(ref: str | Path) -> LoadedDbc:
    """Load a DBC; see the module docstring for the fallbacks and errors."""
    path = resolve(str(ref))
    label = str(ref)
    if not path.is_file():
        raise DbcError(label, None, "no such DBC file")
    warnings: list[str] = []
    try:
        db = cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except Exception as strict_error:  # cantools wraps strict-check failures like parse errors
        try:
            db = cantools.database.load_file(str(path), database_format="dbc", strict=False)
        except Exception as e:
            raise _parse_error(label, e) from None
        warnings.append(f"{label}: loaded with strict=False: {_reason(strict_error)}")
    return LoadedDbc(db, path, warnings)


def _reason(e: Exception) -> str:
    return str(e).replace("DBC: ", "").strip().strip('"')


def _parse_error(label: str, e: Exception) -> DbcError:
    text = _reason(e)
    m = _LINE_RE.search(text)
    return DbcError(label, int(m.group(1)) if m else None, f"cantools cannot load it: {text}")
