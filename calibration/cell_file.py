"""The one calibration file: a cell TOML (`celebi.cell`'s format) that lists the measured frames.

Each calibration lays its frame and its record (`celebi.cell.CalibrationRecord`: date, method,
residuals) over what the file already holds — hand-eye the camera mount, the container run the
container frame, the pivot the TCP — and leaves the rest as it was, so one file gathers a cell's
calibrations and the agents read it as their ``cell`` (``--cell FILE``): the camera agent (its
camera's pose), the robot agent (planning and the safety guard, the TCP it sends the controller)
and the loop's model all take the frames from it, and nothing else keeps a copy.
"""

from __future__ import annotations

import datetime
import os
import tempfile
from pathlib import Path

import tomli_w

from celebi.cell import CALIBRATED_FRAMES, Cell, load_cell
from celebi.config_io import deep_merge, read_toml
from celebi.errors import ConfigError
from celebi.geometry import Pose

HEADER = """\
# Calibration of a Celebi cell, in the cell's own format (celebi/cells/default.toml): only what was
# measured is listed, the rest comes from the packaged default cell (or the file this one started
# from). Written by `celebi-agent calibrate ...`; give it to the agents as their cell (--cell FILE).
# [calibration.*] says when and how each frame was measured, with its residuals.
"""


def now_iso() -> str:
    return datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat()


def write_calibration(path: str | Path, name: str, pose: Pose, record: dict,
                      base: dict | None = None, also: dict | None = None) -> Cell:
    """Lay the frame ``name`` measures (a key of `CALIBRATED_FRAMES`) and its ``record`` over the cell
    file at ``path`` (created if missing, starting from ``base``: more cell tables, e.g. a nominal
    cell's own), with ``also`` (more cell tables the same run measured, e.g. the board's mount),
    atomically; returns the cell the file now describes (validated before it replaces the old file)."""
    if name not in CALIBRATED_FRAMES:
        raise ConfigError(f"unknown calibration {name!r}; allowed: {sorted(CALIBRATED_FRAMES)}")
    section, key = CALIBRATED_FRAMES[name].split(".")
    tables = deep_merge(also or {}, {section: {key: pose.to_dict()}})
    return write_cell_tables(path, name, tables, record, base)


def write_cell_tables(path: str | Path, name: str, tables: dict, record: dict,
                      base: dict | None = None) -> Cell:
    """Lay cell ``tables`` (what calibration ``name`` measured: a frame, or the identified ``[soil]``)
    and the calibration's ``record`` over the cell file at ``path`` (created from ``base`` if
    missing), atomically; returns the cell the file now describes (validated before it replaces the
    old file)."""
    path = Path(path)
    data = read_toml(path, "calibration file") if path.is_file() else dict(base or {})
    data = deep_merge(data, {**tables, "calibration": {name: {"date": now_iso(), **record}}})
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".toml")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(HEADER + "\n" + tomli_w.dumps(data))
        load_cell(Path(tmp))  # a result the cell model refuses never replaces a good file
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return load_cell(path)
