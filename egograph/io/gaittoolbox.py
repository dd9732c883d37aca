"""Importer for the Gait Reconstruction Toolbox's "Neura Sparse" trials
(Xsens MTw IMUs on the lower body, Vicon optical reference).

::

    <directory>/imu/<trial>-<Sensor>.csv             9 IMUs, 100 Hz  --> Recording.imus
    <directory>/vicon/<trial>.csv                    Vicon, 100 Hz   --> Truth.keypoints, q_world_segment
    <directory>/step-detect/<trial>-revStepDetect.csv                --> Truth.contacts
    <directory>/calib/<trial>-Calib-SensorYawFixWorldFrame.txt       --> Truth.imu_world_alignment

Every file is CSV: optional comment lines starting with ``//`` (``fs=100
nSamples=955``, ``frame=world``, ...), one header line, then numbers. All
files of a trial hold the same samples (same index range of the raw
recording), so the sample index is the common clock: stamps are
``k * 10 ms`` from 0.

Conventions, established from the data (S02-Trial-Walk-1)
---------------------------------------------------------

World (Vicon) frame
    Right-handed, **z up**, metres, floor at z = 0: the pelvis origin is at
    0.90-0.98 m, the ankle joint centres at 0.06-0.08 m and the toe markers at
    0.03-0.05 m during foot-flat. The subject walks along -y, turns and walks
    back along +y. This is already egograph's world (x, y horizontal, z up),
    so positions are used unchanged.

IMU files
    ``ori_1..4`` is (w, x, y, z), sensor to the sensor's own world frame
    (the Xsens fusion's): ``R_world_sensor @ acc`` is +9.8 m/s^2 along z at
    rest, so that world is also z up; ``acc`` is specific force in the sensor
    frame [m/s^2]; ``gyr`` is the angular velocity in the sensor frame
    [rad/s] (it matches ``log(R_k^T R_k+1) / dt`` with correlation > 0.97 on
    every axis). Each sensor's world differs from the Vicon world by a
    heading (yaw) rotation; ``mag`` is not imported (egograph streams carry
    no magnetometer).

Vicon segment quaternions (``qRPV``, ``qLTH``, ...; w first, segment to world)
    Columns of ``R_world_seg``, checked against the joint centres:

    * pelvis ``qRPV``: x forward (along the walking direction), y exactly
      along the right-to-left hip centre line, z up;
    * thighs ``q?TH`` and shanks ``q?SK``: z exactly along the distal-to-
      proximal line (knee->hip, ankle->knee), x forward, y left (knee
      flexion is a positive rotation about y, as in egograph);
    * feet ``q?FT``: **z along ankle->toe marker** (forward), **x down**
      (towards the sole), y left.

    Pelvis, thighs and shanks therefore already use egograph's segment
    convention (x forward, y left, z up, identity when standing upright). The
    feet are converted: ``R_world_foot = R_world_viconfoot @ R_VICONFOOT_FOOT``
    with ``R_VICONFOOT_FOOT = rot_y(-pi/2 - FOOT_FLAT_PITCH_RAD)``, which maps
    Vicon (z, y, -x) onto egograph (x, y, z) and then pitches the frame so that
    it is level when the foot is flat: in foot-flat the ankle->toe marker
    line points 9.8 deg (left) and 10.9 deg (right) below horizontal.

Keypoints
    pelvis = ``PELV`` (Vicon pelvis origin, mid-ASIS: 4.6 cm anterior and
    9.8 cm superior of the hip-centre midpoint in the pelvis frame), hips =
    ``LFEP``/``RFEP``, knees = ``LFEO``/``RFEO``, ankles = ``LTIO``/``RTIO``;
    the upper-body keypoints are NaN (no markers there).

Step flags (``stepL``, ``stepR``)
    1 = that foot is on the ground and stationary: ankle speed 0.04 m/s when
    1 against 1.1 m/s when 0, ankle 4 cm lower. The flags cover only the
    foot-flat part of stance (23 % and 30 % of the samples, where walking
    stance is ~60 %): a flag starts after heel strike, once the ankle has
    stopped, and ends at heel rise, while the toe is still planted. They are
    imported as ``Truth.contacts`` unchanged; heel-strike and push-off
    frames read as no contact.

Calibration files
    ``<trial>-Calib-SensorYawFixWorldFrame.txt`` (per trial; Pelvis,
    L/R_LowLeg, L/R_Foot) is the yaw rotation from that sensor's own world to
    the Vicon world, ``q_vicon_sensor = q_fix * q_world_sensor``: the toolbox
    left-multiplies it (``quatmultiply(calibYawFix.ori, ori)``) and fits it
    by matching the sensor's world acceleration to the Vicon acceleration of
    the pelvis/ankle (``calcCalibAnkleSensorW2PelvisWFromVicon``); re-fitting
    that here gives -9.5 / -49.0 / +17.0 / +11.0 / +8.0 deg against the
    file's -8.0 / -49.0 / +16.9 / +8.3 / +7.6.
    It is imported as ``Truth.imu_world_alignment`` (only for those five
    sensors). ``<subject>-Calib-SensorW2V.txt`` (per subject) is identity
    except for L/R_LowLeg, its R_LowLeg yaw (+28.9 deg) disagrees with this
    trial's data (+17 deg), and the publisher documents it as unused; it is
    not read.

IMU placement (``along``, nominal)
    Fitted by matching each sensor's acceleration to the Vicon acceleration
    of points along its segment: thighs 0.5, ankle sensors ``L/R_LowLeg``
    0.8 (the publisher: "slightly above the ankle"), shank sensors
    ``L/R_LowLeg2`` 0.3, feet 0.6 of ankle->ball, pelvis 0.0 (sacrum).

Nominal mountings (:data:`NOMINAL_R_SEGMENT_SENSOR`)
    egograph's rig has no mounting rotation: a sensor's frame is nominally
    its segment's (x forward, y left, z up). The MTx frames are not: each
    sensor lies flat on a face of its segment with its z axis out of the skin
    and its x axis along the segment, towards the proximal joint. The faces:
    pelvis on the sacrum ("pelvis backside", publisher), feet on the instep
    ("w/ shoes", publisher), thighs and mid-shanks ``L/R_LowLeg2`` on the
    front; the ankle sensors ``L/R_LowLeg`` on the lateral side (not
    documented; read from the IMUs alone: their x axis carries gravity while
    standing and their z axis is the main axis of their angular velocity
    while walking, so z is medio-lateral). These are 90-degree placements;
    the true mountings differ by 10 to 30 deg (strap, tissue, pelvic tilt),
    which the estimator has to find. :func:`nominal_sensor_frames`
    re-expresses the streams in those nominal frames, so that egograph's
    identity mounting is the nominal one.

Truth mountings (``Truth.imu_mountings``)
    For the five sensors with a yaw fix, ``R_segment_sensor`` is the chordal
    mean over the trial of ``R_world_seg^T R_fix R_world_sensor`` (Vicon
    segment, fixed sensor orientation); its spread over the trial (soft
    tissue, marker noise) is 4 deg (pelvis) to 9 deg (ankles) on average,
    and it inherits the yaw fix's own error (2-3 deg, above). The other four
    sensors have no known world alignment and no truth mounting.
"""

from __future__ import annotations

import dataclasses
import io
import logging
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from egograph import lie
from egograph.body import skeleton as sk
from egograph.recording import ImuPlacement, ImuStream, Recording, Rig, Truth

log = logging.getLogger(__name__)

__all__ = [
    "load_gaittoolbox",
    "nominal_sensor_frames",
    "SENSORS",
    "NOMINAL_R_SEGMENT_SENSOR",
    "FOOT_FLAT_PITCH_RAD",
    "R_VICONFOOT_FOOT",
]

DEFAULT_TRIAL = "S02-Trial-Walk-1"


@dataclass(frozen=True)
class _Sensor:
    """One IMU of the dataset: file suffix, egograph id, segment, nominal ``along``."""

    source: str
    name: str
    segment: str
    along: float


SENSORS: tuple[_Sensor, ...] = (
    _Sensor("Pelvis", "pelvis", "pelvis", 0.0),
    _Sensor("L_UpLeg", "l_thigh", "l_thigh", 0.5),
    _Sensor("R_UpLeg", "r_thigh", "r_thigh", 0.5),
    _Sensor("L_LowLeg", "l_shank", "l_shank", 0.8),
    _Sensor("R_LowLeg", "r_shank", "r_shank", 0.8),
    _Sensor("L_LowLeg2", "l_shank2", "l_shank", 0.3),
    _Sensor("R_LowLeg2", "r_shank2", "r_shank", 0.3),
    _Sensor("L_Foot", "l_foot", "l_foot", 0.6),
    _Sensor("R_Foot", "r_foot", "r_foot", 0.6),
)
"""The nine IMUs: ``L/R_LowLeg`` sit just above the ankle, ``L/R_LowLeg2`` mid-shank."""

_SENSOR_BY_SOURCE = {s.source: s for s in SENSORS}


def _on_face(x_seg: tuple[float, float, float], z_seg: tuple[float, float, float]) -> np.ndarray:
    """(3, 3) ``R_segment_sensor`` of a sensor whose x and z axes point along
    ``x_seg`` and ``z_seg`` in the segment frame (y completes the right hand)."""
    x, z = np.array(x_seg, dtype=float), np.array(z_seg, dtype=float)
    return np.stack([x, np.cross(z, x), z], axis=1)


_UP, _DOWN, _FORWARD, _BACK, _LEFT, _RIGHT = (0, 0, 1), (0, 0, -1), (1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0)

NOMINAL_R_SEGMENT_SENSOR: dict[str, np.ndarray] = {
    "pelvis": _on_face(_UP, _BACK),
    "l_thigh": _on_face(_UP, _FORWARD),
    "r_thigh": _on_face(_UP, _FORWARD),
    "l_shank": _on_face(_UP, _LEFT),
    "r_shank": _on_face(_UP, _RIGHT),
    "l_shank2": _on_face(_UP, _FORWARD),
    "r_shank2": _on_face(_UP, _FORWARD),
    "l_foot": _on_face(_BACK, _UP),
    "r_foot": _on_face(_BACK, _UP),
}
"""Sensor id -> (3, 3) nominal ``R_segment_sensor`` (module docstring): x
along the segment towards the proximal joint, z out of the skin."""

VICON_KEYPOINTS: dict[str, str] = {
    "pelvis": "PELV",
    "l_hip": "LFEP", "r_hip": "RFEP",
    "l_knee": "LFEO", "r_knee": "RFEO",
    "l_ankle": "LTIO", "r_ankle": "RTIO",
}
"""egograph keypoint -> Vicon position (3 columns ``<name>_1..3``)."""

VICON_SEGMENTS: dict[str, str] = {
    "pelvis": "qRPV",
    "l_thigh": "qLTH", "r_thigh": "qRTH",
    "l_shank": "qLSK", "r_shank": "qRSK",
    "l_foot": "qLFT", "r_foot": "qRFT",
}
"""egograph segment -> Vicon segment quaternion (4 columns, w first)."""

FOOT_FLAT_PITCH_RAD = float(np.radians(10.0))
"""Angle [rad] of the Vicon ankle->toe marker line below horizontal when the
foot is flat (measured 9.8 deg left, 10.9 deg right on S02-Trial-Walk-1)."""

R_VICONFOOT_FOOT = lie.rot_y(-np.pi / 2 - FOOT_FLAT_PITCH_RAD)
"""(3, 3) egograph foot frame in the Vicon foot frame (see the module docstring)."""

_IMU_COLUMNS = ("ori", 4), ("acc", 3), ("gyr", 3)
_STEP_COLUMNS = ("stepL", "stepR")
_CALIB_COLUMNS = ("name", "q_ori_1", "q_ori_2", "q_ori_3", "q_ori_4")


# --------------------------------------------------------------------------
# files
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class _Table:
    """A numeric CSV file: its ``//`` comment fields, column names and (N, C) values."""

    path: Path
    meta: dict[str, str]
    columns: tuple[str, ...]
    values: np.ndarray

    @property
    def num_rows(self) -> int:
        return int(self.values.shape[0])

    def block(self, prefix: str, width: int) -> np.ndarray:
        """(N, width) values of the columns ``<prefix>_1 .. <prefix>_<width>``."""
        return self.values[:, [self.columns.index(c) for c in _block_names(prefix, width)]]


def _block_names(prefix: str, width: int) -> list[str]:
    return [f"{prefix}_{i}" for i in range(1, width + 1)]


def _read_lines(path: Path) -> list[str]:
    if not path.is_file():
        raise ValueError(f"{path}: file not found")
    return path.read_text().splitlines()


def _read_table(path: Path, required: list[str]) -> _Table:
    """Read a numeric CSV with ``//`` comments; check columns and finiteness."""
    lines = _read_lines(path)
    comments = [ln[2:] for ln in lines if ln.startswith("//")]
    body = [ln for ln in lines if ln.strip() and not ln.startswith("//")]
    if not body:
        raise ValueError(f"{path}: no header line")
    columns = tuple(c.strip() for c in body[0].split(","))
    missing = [c for c in required if c not in columns]
    if missing:
        raise ValueError(f"{path}: missing columns {missing} (has {list(columns)})")
    if len(body) < 2:
        raise ValueError(f"{path}: no data rows")
    try:
        values = np.loadtxt(io.StringIO("\n".join(body[1:])), delimiter=",", ndmin=2)
    except ValueError as e:
        raise ValueError(f"{path}: unreadable data ({e})") from None
    if values.shape[1] != len(columns):
        raise ValueError(f"{path}: {values.shape[1]} values per row but {len(columns)} columns")
    bad = ~np.isfinite(values)
    if np.any(bad):
        row, col = np.argwhere(bad)[0]
        raise ValueError(f"{path}: non-finite value in data row {row}, column {columns[col]!r}")
    meta = dict(re.findall(r"(\w+)=(\S+)", " ".join(comments)))
    _check_meta(path, meta, values.shape[0])
    return _Table(path, meta, columns, values)


_EXPECTED_META = {"frame": "world", "posUnit": "m"}


def _check_meta(path: Path, meta: dict[str, str], num_rows: int) -> None:
    """The ``//`` fields, where present, must match the data and egograph's units."""
    if "nSamples" in meta and meta["nSamples"] != str(num_rows):
        raise ValueError(f"{path}: header says nSamples={meta['nSamples']} but has {num_rows} rows")
    for key, expected in _EXPECTED_META.items():
        if meta.get(key, expected) != expected:
            raise ValueError(f"{path}: header says {key}={meta[key]}, expected {expected}")


def _read_calib(path: Path) -> dict[str, np.ndarray]:
    """``name,q_ori_1..4`` file -> source sensor name -> (4,) unit quaternion (w, x, y, z)."""
    lines = [ln for ln in _read_lines(path) if ln.strip()]
    if not lines or tuple(c.strip() for c in lines[0].split(",")) != _CALIB_COLUMNS:
        raise ValueError(f"{path}: header must be {','.join(_CALIB_COLUMNS)}")
    out = {}
    for i, ln in enumerate(lines[1:]):
        fields = [f.strip() for f in ln.split(",")]
        try:
            if len(fields) != 5:
                raise ValueError(f"expected 5 fields, got {len(fields)}")
            q = np.array([float(f) for f in fields[1:]])
        except ValueError as e:
            raise ValueError(f"{path}: row {i}: {e}") from None
        out[fields[0]] = lie.check_unit_quaternions(q, f"{path} ({fields[0]})")
    return out


def _check_same_count(tables: list[_Table], num: int, reference: Path) -> None:
    for t in tables:
        if t.num_rows != num:
            raise ValueError(f"{t.path}: {t.num_rows} samples but {reference.name} has {num}")


def _sample_period_ns(tables: list[_Table]) -> int:
    """Common sample period [ns] from the files' ``fs`` comments (all must agree)."""
    rates = {t.path: float(t.meta["fs"]) for t in tables if "fs" in t.meta}
    if not rates:
        raise ValueError(f"{tables[0].path}: no 'fs=' sample rate in the comment lines")
    first = next(iter(rates.values()))
    for path, fs in rates.items():
        if fs <= 0 or fs != first:
            raise ValueError(f"{path}: sample rate fs={fs} differs from {first} or is not positive")
    return int(round(1e9 / first))


# --------------------------------------------------------------------------
# conversion to egograph types
# --------------------------------------------------------------------------


def _quaternions(table: _Table, prefix: str) -> np.ndarray:
    """(N, 4) unit quaternions (w, x, y, z) from the columns ``<prefix>_1..4``."""
    return lie.check_unit_quaternions(table.block(prefix, 4), f"{table.path} ({prefix}_1..4)")


def _imu_stream(sensor: _Sensor, table: _Table, stamps_ns: np.ndarray) -> ImuStream:
    return ImuStream(
        name=sensor.name,
        stamps_ns=stamps_ns,
        q_world_sensor=_quaternions(table, "ori"),
        specific_force=table.block("acc", 3),
        angular_velocity=table.block("gyr", 3),
    )


def _keypoints(vicon: _Table) -> np.ndarray:
    """(N, 15, 3) keypoints [m] in the order of ``skeleton.KEYPOINTS``; NaN where Vicon has none."""
    kp = np.full((vicon.num_rows, len(sk.KEYPOINTS), 3), np.nan)
    for i, name in enumerate(sk.KEYPOINTS):
        if name in VICON_KEYPOINTS:
            kp[:, i] = vicon.block(VICON_KEYPOINTS[name], 3)
    return kp


def _segment_orientations(vicon: _Table) -> tuple[tuple[str, ...], np.ndarray]:
    """Segment names and (N, S, 4) orientations (w, x, y, z) in egograph's segment convention."""
    names = tuple(VICON_SEGMENTS)
    q = np.stack([_quaternions(vicon, VICON_SEGMENTS[n]) for n in names], axis=1)
    feet = [i for i, n in enumerate(names) if n.endswith("_foot")]
    R_feet = lie.quat_to_matrix(q[:, feet]) @ R_VICONFOOT_FOOT
    q[:, feet] = lie.matrix_to_quat(R_feet)
    return names, q


def _world_alignment(calib: dict[str, np.ndarray], path: Path) -> dict[str, np.ndarray]:
    """Yaw fixes keyed by egograph sensor id (sensor's world -> Vicon world)."""
    out = {}
    for source, q in calib.items():
        if source not in _SENSOR_BY_SOURCE:
            log.warning("%s: ignoring calibration of unknown sensor %r", path, source)
            continue
        out[_SENSOR_BY_SOURCE[source].name] = q
    return out


def _true_mountings(
    imus: dict[str, np.ndarray], alignment: dict[str, np.ndarray], segments: dict[str, np.ndarray]
) -> dict[str, np.ndarray]:
    """Sensor id -> (4,) R_segment_sensor (w, x, y, z) of the sensors with a
    world alignment: chordal mean over the samples (module docstring).

    Args:
        imus: sensor id -> (N, 4) q_world_sensor; alignment: sensor id -> (4,)
        yaw fix; segments: segment name -> (N, 3, 3) Vicon R_world_seg.
    """
    out = {}
    for s in SENSORS:
        if s.name not in alignment or s.segment not in segments:
            continue
        R_fix = lie.quat_to_matrix(alignment[s.name])
        M = np.swapaxes(segments[s.segment], -1, -2) @ R_fix @ lie.quat_to_matrix(imus[s.name])
        out[s.name] = lie.matrix_to_quat(lie.project_to_rotation(M.mean(axis=0)))
    return out


def _contacts(steps: _Table) -> np.ndarray:
    flags = steps.values[:, [steps.columns.index(c) for c in _STEP_COLUMNS]]
    if not np.all(np.isin(flags, (0.0, 1.0))):
        raise ValueError(f"{steps.path}: step flags must be 0 or 1")
    return flags.astype(bool)


def _vicon_columns() -> list[str]:
    cols = [c for p in VICON_KEYPOINTS.values() for c in _block_names(p, 3)]
    return cols + [c for q in VICON_SEGMENTS.values() for c in _block_names(q, 4)]


def load_gaittoolbox(directory: str | Path, trial: str = DEFAULT_TRIAL) -> Recording:
    """Load one Neura Sparse trial as a :class:`Recording`.

    Args:
        directory: folder holding ``imu/``, ``vicon/``, ``step-detect/`` and
            ``calib/`` (e.g. ``../shared/data/imu/gaittoolbox-s02-walk``).
        trial: trial name, ``<subject>-Trial-<movement>-<n>``.

    Returns:
        A recording with no cameras and no headset; nine IMU streams (ids in
        :data:`SENSORS`) at the files' rate (100 Hz, int64 ns stamps from 0);
        truth at the same stamps: keypoints (N, 15, 3) [m] (lower body only,
        the rest NaN), pelvis/thigh/shank/foot orientations in egograph's
        segment convention, contacts (N, 2) (left, right; foot-flat),
        per-sensor yaw alignment of the IMU worlds to the Vicon world, and
        the mountings of the sensors that have one (module docstring). The
        IMU streams are in the sensors' own (MTx) frames; see
        :func:`nominal_sensor_frames`.

    Raises:
        ValueError: a file is missing or malformed (wrong columns, NaN,
            sample counts that differ between files, non-unit quaternions);
            the message names the file.
    """
    root = Path(directory)
    vicon = _read_table(root / "vicon" / f"{trial}.csv", _vicon_columns())
    imu_names = [c for p, w in _IMU_COLUMNS for c in _block_names(p, w)]
    imus = {s: _read_table(root / "imu" / f"{trial}-{s.source}.csv", imu_names) for s in SENSORS}
    steps = _read_table(root / "step-detect" / f"{trial}-revStepDetect.csv", list(_STEP_COLUMNS))
    calib_path = root / "calib" / f"{trial}-Calib-SensorYawFixWorldFrame.txt"
    calib = _read_calib(calib_path)

    tables = [vicon, *imus.values(), steps]
    _check_same_count(tables, vicon.num_rows, vicon.path)
    stamps_ns = np.arange(vicon.num_rows, dtype=np.int64) * _sample_period_ns(tables)

    segment_names, q_world_segment = _segment_orientations(vicon)
    alignment = _world_alignment(calib, calib_path)
    R_world_segment = {n: lie.quat_to_matrix(q_world_segment[:, i]) for i, n in enumerate(segment_names)}
    truth = Truth(
        stamps_ns=stamps_ns,
        keypoints=_keypoints(vicon),
        segment_names=segment_names,
        q_world_segment=q_world_segment,
        imu_mountings=_true_mountings({s.name: _quaternions(t, "ori") for s, t in imus.items()}, alignment, R_world_segment),
        contacts=_contacts(steps),
        imu_world_alignment=alignment,
    )
    rig = Rig(
        cameras=(),
        imus=tuple(ImuPlacement(s.name, s.segment, s.along) for s in SENSORS),
        keypoint_names=sk.KEYPOINTS,
    )
    log.info("loaded %s from %s: %d samples, %d IMUs", trial, root, vicon.num_rows, len(imus))
    return Recording(
        rig=rig,
        headset=None,
        keypoints={},
        imus={s.name: _imu_stream(s, t, stamps_ns) for s, t in imus.items()},
        truth=truth,
        meta={
            "source": "gaittoolbox neura-sparse01 (Sy et al.)",
            "subject": trial.split("-")[0],
            "trial": trial,
            "license": "GPL-3.0",
            "sensor_sources": ",".join(f"{s.name}={s.source}" for s in SENSORS),
        },
    )


def nominal_sensor_frames(rec: Recording) -> Recording:
    """``rec`` with every IMU stream re-expressed in its nominal segment-aligned
    frame (:data:`NOMINAL_R_SEGMENT_SENSOR`), so that egograph's identity
    mounting is the nominal placement.

    With ``R_n = NOMINAL_R_SEGMENT_SENSOR[name]`` the new sensor frame ``v``
    has ``R_segment_v = I`` when the sensor sits as nominal:
    ``R_world_v = R_world_sensor R_n^T``; specific force and angular velocity
    become ``R_n a``; the truth mountings ``R_segment_v = R_segment_sensor R_n^T``.
    Streams of sensors without a nominal mounting are left unchanged (logged).
    """
    imus = {}
    for name, st in rec.imus.items():
        R_n = NOMINAL_R_SEGMENT_SENSOR.get(name)
        if R_n is None:
            log.warning("IMU %s has no nominal mounting: left in its own frame", name)
            imus[name] = st
            continue
        R = lie.quat_to_matrix(st.q_world_sensor) @ R_n.T
        imus[name] = ImuStream(
            name=st.name,
            stamps_ns=st.stamps_ns,
            q_world_sensor=lie.matrix_to_quat(R),
            specific_force=st.specific_force @ R_n.T,
            angular_velocity=st.angular_velocity @ R_n.T,
        )
    truth = rec.truth
    if truth is not None and truth.imu_mountings:
        mountings = {
            n: lie.matrix_to_quat(lie.quat_to_matrix(q) @ NOMINAL_R_SEGMENT_SENSOR[n].T)
            if n in NOMINAL_R_SEGMENT_SENSOR else q
            for n, q in truth.imu_mountings.items()
        }
        truth = dataclasses.replace(truth, imu_mountings=mountings)
    return dataclasses.replace(rec, imus=imus, truth=truth)
