"""Atomic persistence of the estimator state and the last estimate across daemon restarts.

A save writes a temporary file in the target's directory, fsyncs it, renames it over the target
and fsyncs the directory, so a crash or ``SIGKILL`` at any instant leaves either the previous file
or the new one, never a mix. Loading never raises: a missing, unreadable, corrupt or incompatible
file is reported (``LoadResult.problem``) and the daemon starts from scratch.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from canmass.core.types import Estimate, Status

log = logging.getLogger(__name__)

KIND = "canmass-state"
VERSION = 1


@dataclass(frozen=True)
class LoadResult:
    """What ``load_state`` found: the pipeline's state and last estimate, or why nothing."""

    pipeline: dict[str, Any] | None = None
    last_estimate: Estimate | None = None
    saved_at: float | None = None
    problem: str | None = None  #: ``None`` when the file was read and is well formed


def _tmp_prefix(path: Path) -> str:
    return f".{path.name}.tmp."


def encode_state(
    pipeline_state: dict[str, Any], last: Estimate | None, *, saved_at: float, meta: dict[str, Any]
) -> bytes:
    """The file content: one JSON document (``allow_nan`` off, so it is strictly parseable)."""
    doc = {
        "kind": KIND,
        "version": VERSION,
        "saved_at": saved_at,
        "meta": meta,
        "pipeline": pipeline_state,
        "last_estimate": None if last is None else last.to_json_dict(),
    }
    return (json.dumps(doc, allow_nan=False, separators=(",", ":")) + "\n").encode()


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically: tmp file, fsync, rename, fsync the directory."""
    path = Path(path)
    directory = path.parent
    tmp = directory / f"{_tmp_prefix(path)}{os.getpid()}"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o600)
    try:
        view = memoryview(data)
        while view:
            n = os.write(fd, view)
            view = view[n:]
        os.fsync(fd)
    except BaseException:
        os.close(fd)
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    os.close(fd)
    os.replace(tmp, path)
    dfd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


def save_state(
    path: Path,
    pipeline_state: dict[str, Any],
    last: Estimate | None,
    *,
    meta: dict[str, Any] | None = None,
    saved_at: float | None = None,
) -> None:
    """Persist the pipeline's ``state_dict()`` and the last estimate (raises ``OSError``)."""
    data = encode_state(
        pipeline_state,
        last,
        saved_at=time.time() if saved_at is None else saved_at,
        meta=meta or {},
    )
    atomic_write(Path(path), data)


def _estimate_from(d: Any) -> Estimate:
    if not isinstance(d, dict):
        raise ValueError("last_estimate is not an object")
    status = d["status"]
    st = Status[status] if isinstance(status, str) else Status(int(status))
    return Estimate(
        t=float(d["t"]),
        mass_kg=float(d["mass_kg"]),
        mass_std_kg=float(d["mass_std_kg"]),
        status=st,
        updates=int(d["updates"]),
    )


def load_state(path: Path) -> LoadResult:
    """Read a state file; never raises (see ``LoadResult.problem``)."""
    path = Path(path)
    try:
        text = path.read_bytes()
    except FileNotFoundError:
        return LoadResult(problem="no state file yet")
    except OSError as e:
        return LoadResult(problem=f"cannot read: {e.strerror or e}")
    try:
        doc = json.loads(text)
    except (ValueError, UnicodeDecodeError) as e:
        return LoadResult(problem=f"corrupt (not JSON: {e})")
    if not isinstance(doc, dict) or doc.get("kind") != KIND:
        return LoadResult(problem="not a canmass state file")
    if doc.get("version") != VERSION:
        return LoadResult(problem=f"state version {doc.get('version')!r}, expected {VERSION}")
    pipeline = doc.get("pipeline")
    if not isinstance(pipeline, dict):
        return LoadResult(problem="corrupt (no pipeline state)")
    last = None
    if doc.get("last_estimate") is not None:
        try:
            last = _estimate_from(doc["last_estimate"])
        except (KeyError, ValueError, TypeError) as e:
            return LoadResult(problem=f"corrupt last_estimate ({e})")
    saved_at = doc.get("saved_at")
    return LoadResult(
        pipeline=pipeline,
        last_estimate=last,
        saved_at=float(saved_at) if isinstance(saved_at, int | float) else None,
    )


def remove_stale_tmp(path: Path) -> int:
    """Delete temporary files a killed process left next to ``path``; return how many."""
    path = Path(path)
    n = 0
    try:
        entries = list(path.parent.iterdir())
    except OSError:
        return 0
    prefix = _tmp_prefix(path)
    for p in entries:
        if p.name.startswith(prefix):
            with contextlib.suppress(OSError):
                p.unlink()
                n += 1
    return n
