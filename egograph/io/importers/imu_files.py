"""IMU samples from a generic CSV file: time, orientation, accelerometer and
gyroscope per row, one file per sensor.

Columns are found by the header's names or given in order (the rig file's
``columns`` or ``egograph import --imu-columns``), with egograph's names:

    t            time (unit: the header's suffix ``_s``/``_ms``/``_us``/``_ns``,
                 or ``time_unit``; Xsens ``SampleTimeFine`` is in 100 us)
    qw qx qy qz  orientation, sensor to the sensor's own world (z up; any
                 heading: the estimator has one heading unknown per IMU)
    ax ay az     accelerometer: specific force in the sensor frame, gravity
                 included (+9.81 up at rest) [m/s^2, or g with acc_unit: g]
    gx gy gz     gyroscope in the sensor frame [rad/s, or deg/s]
    _            a column to skip (only in a given order)

Header names are matched case- and separator-insensitively: ``qw``,
``q_w``, ``quat_w``, ``orientation_w``, Xsens ``Quat_q0..q3`` (w first);
``ax``, ``acc_x``, ``accel_x``, ``Acc_X``; ``gx``, ``gyr_x``, ``gyro_x``,
``angular_velocity_x``; ``t``, ``time``, ``timestamp``, ``stamp``. Free
acceleration (Xsens ``FreeAcc``, gravity removed) is refused: the factor
needs specific force. Rows holding NaN are dropped and logged; stamps must
increase; quaternions must be unit within 1e-3 (then normalised).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from egograph import lie
from egograph.io.importers import ImportFileError
from egograph.io.importers.tables import drop_nonfinite_rows, read_table, stamps_ns
from egograph.recording import ImuStream

COLUMNS = ("t", "qw", "qx", "qy", "qz", "ax", "ay", "az", "gx", "gy", "gz")
SKIP = "_"
TIME_UNITS_NS = {"s": 1e9, "ms": 1e6, "us": 1e3, "ns": 1.0, "sampletimefine": 1e5}
ACC_UNITS = {"m/s^2": 1.0, "g": 9.80665}
GYRO_UNITS = {"rad/s": 1.0, "deg/s": np.pi / 180.0}

_PREFIXES = {
    "q": ("q", "quat", "quaternion", "orientation", "ori"),
    "a": ("a", "acc", "accel", "accelerometer", "acceleration", "specificforce"),
    "g": ("g", "gyr", "gyro", "gyroscope", "angularvelocity", "angvel", "omega"),
}
_TIME_NAMES = ("t", "time", "timestamp", "stamp", "sampletimefine")
_XSENS_QUATERNION = {"quatq0": "qw", "quatq1": "qx", "quatq2": "qy", "quatq3": "qz"}


def _normalised(name: str) -> str:
    return re.sub(r"[^a-z0-9]", "", name.lower())


def _canonical(header: str) -> tuple[str | None, str | None]:
    """egograph's column name for a header name, and a time unit it carries."""
    n = _normalised(header)
    if n in _XSENS_QUATERNION:
        return _XSENS_QUATERNION[n], None
    if "freeacc" in n:
        raise ImportFileError(f"column {header!r} is free acceleration (gravity removed); "
                              "the accelerometer factor needs specific force (gravity included)")
    if n == "sampletimefine":
        return "t", "sampletimefine"
    for unit in ("ns", "us", "ms", "s"):
        if n.endswith(unit) and n[: -len(unit)] in _TIME_NAMES:
            return "t", unit
    if n in _TIME_NAMES:
        return "t", None
    for kind, prefixes in _PREFIXES.items():
        for axis in "wxyz" if kind == "q" else "xyz":
            if n in {p + axis for p in prefixes}:
                return kind + axis, None
    return None, None


def _column_index(path: Path, header: tuple[str, ...] | None, order: tuple[str, ...] | None,
                  time_unit: str | None) -> tuple[dict[str, int], str]:
    """egograph column name -> index in the file, and the time unit."""
    if order is not None:
        unknown = [c for c in order if c not in COLUMNS and c != SKIP]
        if unknown:
            raise ImportFileError(f"{path}: unknown column names {unknown}; use {list(COLUMNS)} or {SKIP!r} to skip")
        index = {c: i for i, c in enumerate(order) if c != SKIP}
        found_unit = None
    else:
        if header is None:
            raise ImportFileError(f"{path}: no header line; give the column order ({','.join(COLUMNS)})")
        index, found_unit = {}, None
        for i, h in enumerate(header):
            try:
                name, unit = _canonical(h)
            except ImportFileError as exc:
                raise ImportFileError(f"{path}: {exc}") from None
            if name is None:
                continue
            if name in index:
                raise ImportFileError(f"{path}: columns {header[index[name]]!r} and {h!r} both read as {name!r}")
            index[name] = i
            found_unit = found_unit or unit
    missing = [c for c in COLUMNS if c not in index]
    if missing:
        raise ImportFileError(f"{path}: no column for {missing} (header {list(header) if header else None}); "
                              "give the column order if the names differ")
    unit = time_unit or found_unit
    if unit is None:
        raise ImportFileError(f"{path}: the time column's unit is unknown: name it t_s/t_ms/t_us/t_ns or give time_unit")
    if unit not in TIME_UNITS_NS:
        raise ImportFileError(f"{path}: time unit {unit!r} is not one of {list(TIME_UNITS_NS)}")
    return index, unit


def read_imu_csv(
    path: str | Path,
    name: str,
    *,
    columns: tuple[str, ...] | None = None,
    time_unit: str | None = None,
    acc_unit: str = "m/s^2",
    gyro_unit: str = "rad/s",
) -> ImuStream:
    """One IMU's samples (module docstring) as an :class:`ImuStream` named ``name``.

    Args:
        columns: the column order (egograph's names, ``_`` to skip), or None
            to find the columns by the header's names.
        time_unit: unit of the time column, or None for the header's suffix.
        acc_unit: ``m/s^2`` or ``g``; gyro_unit: ``rad/s`` or ``deg/s``.
    """
    table = read_table(path)
    if acc_unit not in ACC_UNITS or gyro_unit not in GYRO_UNITS:
        raise ImportFileError(f"{path}: acc_unit must be one of {list(ACC_UNITS)}, gyro_unit one of {list(GYRO_UNITS)}")
    if columns is not None and len(columns) != table.values.shape[1]:
        raise ImportFileError(f"{path}: {table.values.shape[1]} columns, but the given order names {len(columns)}")
    index, unit = _column_index(table.path, table.columns, columns, time_unit)
    columns_in_file = [index[c] for c in COLUMNS]
    ok = drop_nonfinite_rows(table.path, table.floats(columns_in_file), "sample")
    t = table.values[ok, columns_in_file[0]]
    v = table.floats(columns_in_file)[ok]
    try:
        q = lie.check_unit_quaternions(v[:, 1:5], f"{path}: quaternion of sample")
    except lie.QuaternionError as exc:
        raise ImportFileError(str(exc)) from None
    return ImuStream(
        name=name,
        stamps_ns=stamps_ns(table.path, t, TIME_UNITS_NS[unit]),
        q_world_sensor=q,
        specific_force=v[:, 5:8] * ACC_UNITS[acc_unit],
        angular_velocity=v[:, 8:11] * GYRO_UNITS[gyro_unit],
    )
