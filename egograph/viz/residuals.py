"""Every factor's residual at an estimate, per frame, for the viewer.

::

    Estimate --state_from_estimate--> State --linearize_all (windows of frames)--> [Linearization]
        --residuals_at--> Residuals: per family, cost per frame and series (whitened, raw in units)

The linearisations are the solver's own (:func:`egograph.solvers.graph.linearize_all`,
same configs, same contact inference), so what the viewer shows is what the
smoother minimised. A recording is linearised in windows of frames (memory:
a family's Jacobians are (frames, rows, 75)); each window carries one frame
of context on either side so that the smoothness and contact factors of its
own frames are exact. Contact weights are inferred once on the whole
estimate (:func:`egograph.solvers.graph.contact_beliefs`), as the smoother
does between iterations; the smoother's final weights came from an earlier
iterate, so its contact cost can differ slightly from the one shown here.

Per-frame IMU calibrations (an online estimator's) are honoured by cutting
the windows where the calibration changes.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.factors.core import BodyBatch, CalibrationState, Linearization
from egograph.factors.headset import head_frame
from egograph.factors.contacts import foot_contact_weights
from egograph.factors.keypoints import NUM_KEYPOINTS, RESIDUAL_DIM, KeypointConfig, keypoint_residual
from egograph.recording import Estimate, FisheyeCamera, Rig
from egograph.solvers import graph
from egograph.solvers.graph import FactorsConfig, contact_beliefs, linearize_all, problem_template_lengths
from egograph.solvers.state import State
from egograph.solvers.problem import Problem
from egograph.viz import entities as ent

log = logging.getLogger(__name__)

WINDOW_FRAMES = 1000
"""Frames linearised at once by :func:`linearize_estimate` (about 0.5 GB of Jacobians)."""

def attributed_frames(lin: Linearization) -> np.ndarray:
    """(N,) the frame each item of ``lin`` counts at: its family's
    ``attributed_role`` (:class:`~egograph.solvers.graph.Family`; the first
    frame for a family not in the registry)."""
    fam = graph.FAMILY_BY_NAME.get(lin.family)
    return lin.frames[:, min(0 if fam is None else fam.attributed_role, lin.frames.shape[1] - 1)]


# --------------------------------------------------------------------------
# an estimate as the solver's state
# --------------------------------------------------------------------------


def estimate_calibration(estimate: Estimate, rig: Rig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame IMU calibration of ``estimate`` in rig order.

    Returns ``R_seg_imu`` (N, I, 3, 3), heading (N, I) [rad] and clock
    offset (N, I) [s]; an IMU the estimate has no calibration for keeps
    identity and 0.
    """
    n, names = len(estimate.stamps_ns), [p.name for p in rig.imus]
    R = np.tile(np.eye(3), (n, len(names), 1, 1))
    heading = np.zeros((n, len(names)))
    clock = np.zeros((n, len(names)))
    for i, name in enumerate(names):
        if name in estimate.imu_mountings:
            q = np.asarray(estimate.imu_mountings[name], dtype=float)
            R[:, i] = lie.quat_to_matrix(np.broadcast_to(q, (n, 4)))
        if name in estimate.imu_heading_offsets:
            heading[:, i] = np.broadcast_to(np.asarray(estimate.imu_heading_offsets[name], dtype=float), (n,))
        if name in estimate.imu_clock_offsets:
            clock[:, i] = np.broadcast_to(np.asarray(estimate.imu_clock_offsets[name], dtype=float), (n,))
    return R, heading, clock


def state_from_estimate(estimate: Estimate, rig: Rig, rows: slice = slice(None), calibration_row: int | None = None) -> State:
    """The solver's :class:`State` of ``estimate``'s frames ``rows``.

    The calibration is the one of frame ``calibration_row`` of the estimate
    (default the first of ``rows``): a State holds one calibration.
    """
    T, R_local = BodyModel.from_q(np.asarray(estimate.q)[rows])
    R_mount, heading, clock = estimate_calibration(estimate, rig)
    c = (rows.start or 0) if calibration_row is None else calibration_row
    headset = estimate.headset_clock_offset_s
    calib = CalibrationState(R_mount[c], heading[c], clock[c], 0.0 if headset is None else float(np.ravel(headset)[c]))
    return State(T, R_local, np.asarray(estimate.bone_lengths, dtype=float).copy(), calib)


def estimate_body(estimate: Estimate) -> BodyModel:
    """The body ``estimate.q`` moves: the template with the estimate's bone lengths."""
    return BodyModel.template().with_bone_lengths(estimate.bone_lengths)


def check_on_frames(problem: Problem, estimate: Estimate, frames: np.ndarray) -> None:
    """Raise ValueError unless ``estimate``'s stamps are those of ``frames``."""
    if not np.array_equal(np.asarray(estimate.stamps_ns), problem.stamps_ns[frames]):
        raise ValueError(
            f"the estimate's {len(estimate.stamps_ns)} stamps are not the recording's frames "
            f"({len(frames)} expected): view an estimate made from this recording"
        )


# --------------------------------------------------------------------------
# windows of a problem
# --------------------------------------------------------------------------


def _windows(R_mount: np.ndarray, heading: np.ndarray, clock: np.ndarray, max_frames: int) -> list[tuple[int, int]]:
    """[start, stop) runs of frames with one calibration, at most ``max_frames`` long."""
    n = len(heading)
    if n == 0:
        return []
    changed = np.any(R_mount[1:] != R_mount[:-1], axis=(1, 2, 3)) | np.any(heading[1:] != heading[:-1], axis=1)
    changed |= np.any(clock[1:] != clock[:-1], axis=1)
    cuts = [0, *(np.nonzero(changed)[0] + 1).tolist(), n]
    out = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        out += [(s, min(s + max_frames, b)) for s in range(a, b, max_frames)]
    if len(out) > n // 10 + 1:
        log.warning("the estimate's IMU calibration changes in %d of %d frames: residuals are linearised per run, slowly", len(cuts) - 2, n)
    return out


def _shifted(lin: Linearization, offset: int) -> Linearization:
    return dataclasses.replace(lin, frames=lin.frames + offset) if lin.frames.size else lin


def linearize_estimate(
    problem: Problem, estimate: Estimate, config: FactorsConfig = FactorsConfig(), window_frames: int = WINDOW_FRAMES
) -> Iterator[tuple[np.ndarray, list[Linearization], np.ndarray]]:
    """Every factor of ``problem`` linearised at ``estimate``, window by window.

    Yields ``(frames, linearizations, contact_weights)``: the window's frame
    indices (F,), the linearisations whose frames are problem frame indices
    (they may include a context frame either side; :func:`residuals_at`
    keeps what counts at ``frames``), and the (F, 2) contact weights of the feet.
    The estimate must be on the problem's frames.
    """
    T = problem.num_frames
    check_on_frames(problem, estimate, np.arange(T))
    template = problem_template_lengths(problem, config)
    weights = contact_beliefs(problem, state_from_estimate(estimate, problem.rig), config)
    for a, b in _windows(*estimate_calibration(estimate, problem.rig), window_frames):
        a0, b0 = max(a - 1, 0), min(b + 1, T)
        sub = problem.window(a0, b0)
        state = state_from_estimate(estimate, problem.rig, slice(a0, b0), calibration_row=a)
        lins = linearize_all(sub, state, weights[a0:b0], template, config)
        yield np.arange(a, b), [_shifted(lin, a0) for lin in lins], foot_contact_weights(weights[a:b])


# --------------------------------------------------------------------------
# residuals per frame
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class Series:
    """Scalar series on frames: ``values`` (F, len(labels)), NaN where none;
    ``path`` the entity (:func:`entities.residual_series`)."""

    path: str
    labels: tuple[str, ...]
    values: np.ndarray


@dataclass(frozen=True)
class CameraResiduals:
    """Keypoint residuals of one camera on frames.

    Attributes:
        raw: (F, 15, 3) [px, px, m] reprojection and range error, NaN where unused.
        weight: (F, 15) robust weight rho'(s)/s, NaN where unused.
        whitened: (F, 15) norm of each keypoint's residual rows (kernel applied).
    """

    raw: np.ndarray
    weight: np.ndarray
    whitened: np.ndarray


@dataclass(frozen=True)
class Residuals:
    """The residuals of every family on frames ``frames`` (F,).

    Attributes:
        costs: family -> (F,) cost 0.5 |r|^2 of its factors counted at each
            frame (NaN where it has none; families without frames: their
            whole cost at every frame).
        series: every residual series (:data:`entities.FAMILY_SERIES`).
        cameras: camera name -> its keypoint residuals.
    """

    frames: np.ndarray
    costs: dict[str, np.ndarray]
    series: tuple[Series, ...]
    cameras: dict[str, CameraResiduals]


def _rows(lin: Linearization, frames: np.ndarray) -> np.ndarray:
    """(N,) row in ``frames`` of each item (-1: not counted there); items of a
    family without frames count at every frame (returns None)."""
    if lin.frames.shape[1] == 0:
        return None
    f = attributed_frames(lin)
    pos = np.searchsorted(frames, f)
    pos = np.minimum(pos, len(frames) - 1)
    return np.where(frames[pos] == f, pos, -1)


def _scatter(rows: np.ndarray | None, values: np.ndarray, num_frames: int) -> np.ndarray:
    """(F, k) of item values (N, k) placed at their rows (NaN elsewhere);
    ``rows`` None: the one item's values at every frame."""
    values = np.asarray(values, dtype=float).reshape(len(values), -1)
    if rows is None:
        return np.broadcast_to(values.reshape(1, -1), (num_frames, values.size)).copy()
    out = np.full((num_frames, values.shape[1]), np.nan)
    ok = rows >= 0
    out[rows[ok]] = values[ok]
    return out


def _norm(a: np.ndarray) -> np.ndarray:
    return np.linalg.norm(a, axis=-1)


def _whitened(lin: Linearization) -> np.ndarray:
    return _norm(lin.residual)[:, None]


def residuals_at(
    lins: Sequence[Linearization], frames: np.ndarray, rig: Rig, config: FactorsConfig = FactorsConfig()
) -> Residuals:
    """Per-frame residuals of ``lins`` at the sorted problem frames ``frames``
    (items counted at other frames are left out)."""
    frames = np.asarray(frames, dtype=np.int64)
    F = len(frames)
    by_family: dict[str, list[Linearization]] = {}
    for lin in lins:
        by_family.setdefault(lin.family, []).append(lin)
    costs: dict[str, np.ndarray] = {}
    series: list[Series] = []
    cameras: dict[str, CameraResiduals] = {}
    for family, group in by_family.items():
        per_sensor = family in graph.FAMILY_BY_NAME and graph.FAMILY_BY_NAME[family].per_sensor
        if len(group) > 1 and not per_sensor:
            group = merge_items(group)  # e.g. the items of several windows
        builder = _BUILDERS.get(family, _generic) if len(group) == 1 or per_sensor else _generic
        rows = [_rows(lin, frames) for lin in group]
        cost = np.zeros(F)
        counted = np.zeros(F, dtype=bool)
        for lin, r in zip(group, rows):
            if r is None:
                cost += float(np.sum(lin.cost))
                counted[:] = True
            else:
                ok = r >= 0
                np.add.at(cost, r[ok], lin.cost[ok])
                counted[r[ok]] = True
        costs[family] = np.where(counted, cost, np.nan)
        series += builder(family, group, rows, F, rig, config, cameras)
    return Residuals(frames, costs, tuple(series), cameras)


def _generic(family, group, rows, F, rig, config, cameras) -> list[Series]:
    # several items at one frame (unknown family): the norm over all of them
    sq = np.zeros(F)
    seen = np.zeros(F, dtype=bool)
    for lin, r in zip(group, rows):
        w = _whitened(lin)[:, 0] ** 2
        if r is None:
            sq += w.sum()
            seen[:] = True
        else:
            ok = r >= 0
            np.add.at(sq, r[ok], w[ok])
            seen[r[ok]] = True
    return [Series(ent.residual_series(family, "whitened"), (family,), np.where(seen, np.sqrt(sq), np.nan)[:, None])]


def _single(family: str, lin: Linearization, r, F: int, raw_series: list[tuple[str, tuple[str, ...], np.ndarray]]) -> list[Series]:
    """``whitened`` plus raw series of a family with (at most) one item per frame."""
    out = [Series(ent.residual_series(family, "whitened"), (family,), _scatter(r, _whitened(lin), F))]
    out += [Series(ent.residual_series(family, name), labels, _scatter(r, v, F)) for name, labels, v in raw_series]
    return out


def _headset(family, group, rows, F, rig, config, cameras):
    (lin,), (r,) = group, rows
    raw = lin.raw
    return _single(family, lin, r, F, [
        ("rotation_deg", ("rotation",), np.rad2deg(_norm(raw[:, :3]))[:, None]),
        ("position_m", ("position",), _norm(raw[:, 3:6])[:, None]),
    ])


def _keypoints(family, group, rows, F, rig, config, cameras):
    out = []
    labels = tuple(sk.KEYPOINTS)
    for lin, r in zip(group, rows):
        cam = lin.meta["camera"]
        used = lin.meta["used"]
        n = len(lin.residual)
        whitened = np.where(used, _norm(lin.residual.reshape(n, NUM_KEYPOINTS, RESIDUAL_DIM)), np.nan)
        res = CameraResiduals(
            raw=_scatter(r, lin.raw.reshape(n, -1), F).reshape(F, NUM_KEYPOINTS, RESIDUAL_DIM),
            weight=_scatter(r, lin.meta["weights"], F),
            whitened=_scatter(r, whitened, F),
        )
        cameras[cam] = res
        out += [
            Series(ent.residual_series(family, "whitened", cam), labels, res.whitened),
            Series(ent.residual_series(family, "pixel_px", cam), labels, _norm(res.raw[..., :2])),
            Series(ent.residual_series(family, "range_m", cam), labels, res.raw[..., 2]),
            Series(ent.residual_series(family, "weight", cam), labels, res.weight),
        ]
    return out


def _imu_columns(group, rows, values, n_imu: int, F: int) -> np.ndarray:
    out = np.full((F, n_imu), np.nan)
    for lin, r, v in zip(group, rows, values):
        for i in np.unique(lin.imu):
            m = lin.imu == i
            out[:, i] = _scatter(None if r is None else r[m], v[m], F)[:, 0]
    return out


def _per_imu(family, group, rows, F, rig, series: list[tuple[str, Callable]]) -> list[Series]:
    """``whitened`` and ``series`` (name, raw -> (n, 1) values) of a family with one item per IMU, a column each."""
    labels, n = tuple(p.name for p in rig.imus), len(rig.imus)
    return [
        Series(ent.residual_series(family, name), labels, _imu_columns(group, rows, [fn(g) for g in group], n, F))
        for name, fn in [("whitened", _whitened), *series]
    ]


def _imu_orientation(family, group, rows, F, rig, config, cameras):
    return _per_imu(family, group, rows, F, rig, [("angle_deg", lambda g: np.rad2deg(_norm(g.raw))[:, None])])


def _imu_acceleration(family, group, rows, F, rig, config, cameras):
    labels, n = tuple(p.name for p in rig.imus), len(rig.imus)
    return [
        Series(ent.residual_series(family, "whitened"), labels, _imu_columns(group, rows, [_whitened(g) for g in group], n, F)),
        Series(ent.residual_series(family, "error_m_s2"), labels, _imu_columns(group, rows, [_norm(g.raw)[:, None] for g in group], n, F)),
    ]


def _calibration_prior(family, group, rows, F, rig, config, cameras):
    return _per_imu(family, group, rows, F, rig, [
        ("mounting_deg", lambda g: np.rad2deg(_norm(g.raw[:, :3]))[:, None]),
        ("heading_deg", lambda g: np.rad2deg(g.raw[:, 3:4])),
    ])


def _mounting_twist(family, group, rows, F, rig, config, cameras):
    return _per_imu(family, group, rows, F, rig, [("twist_deg", lambda g: np.rad2deg(g.raw[:, :1]))])


def _bone_length_prior(family, group, rows, F, rig, config, cameras):
    (lin,), (r,) = group, rows
    return _single(family, lin, r, F, [("error_m", sk.BONE_NAMES, lin.raw)])


SYMMETRY_LABELS = tuple(sk.JOINTS[left][2:] for left, _ in sk.LEFT_RIGHT_PAIRS)
"""The left/right pairs of bone_symmetry, by the joint their bones end at ("hip", ...)."""


def _bone_symmetry(family, group, rows, F, rig, config, cameras):
    (lin,), (r,) = group, rows
    return _single(family, lin, r, F, [("difference_m", SYMMETRY_LABELS, lin.raw)])


def _joint_limits(family, group, rows, F, rig, config, cameras):
    (lin,), (r,) = group, rows
    labels = tuple(sk.JOINTS[lim.joint] for lim in config.joint_limits.limits)
    excess = np.rad2deg(_norm(lin.raw.reshape(len(lin.raw), len(labels), 2)))
    return _single(family, lin, r, F, [("excess_deg", labels, excess)])


def _posture(family, group, rows, F, rig, config, cameras):
    (lin,), (r,) = group, rows
    twisted = tuple(config.posture.twist_sigma_rad)
    angles = np.rad2deg(lin.raw)
    return _single(family, lin, r, F, [
        ("twist_deg", twisted, angles[:, : len(twisted)]),
        ("hinge_plane_deg", tuple(config.posture.hinge_plane_sigma_rad), angles[:, len(twisted):]),
    ])


def _learned_prior(family, group, rows, F, rig, config, cameras):
    (lin,), (r,) = group, rows
    return _single(family, lin, r, F, [("angle_deg", config.learned_prior.joints, lin.raw)])


def _floor_clearance(family, group, rows, F, rig, config, cameras):
    (lin,), (r,) = group, rows
    per_foot = lin.raw.reshape(len(lin.raw), 2, -1).max(axis=2)
    return _single(family, lin, r, F, [("penetration_m", ent.FEET_NAMES, per_foot)])


def _contact(family, group, rows, F, rig, config, cameras):
    (lin,), (r,) = group, rows
    n = len(lin.raw)
    speed = _norm(lin.raw[:, :24].reshape(n, 2, 4, 3)).mean(axis=2)
    return _single(family, lin, r, F, [("velocity_m_s", ent.FEET_NAMES, speed), ("height_m", ent.FEET_NAMES, lin.raw[:, 24:26])])


def _smoothness(family, group, rows, F, rig, config, cameras):
    (lin,), (r,) = group, rows
    n = len(lin.raw)
    return _single(family, lin, r, F, [
        ("root_rotation_deg_s", ("root",), np.rad2deg(_norm(lin.raw[:, 0:3]))[:, None]),
        ("root_position_m_s", ("root",), _norm(lin.raw[:, 3:6])[:, None]),
        ("joints_deg_s", sk.JOINTS[1:], np.rad2deg(_norm(lin.raw[:, 6:].reshape(n, sk.NUM_BONES, 3)))),
    ])


_BUILDERS = {
    graph.HEADSET.name: _headset,
    graph.KEYPOINTS.name: _keypoints,
    graph.IMU_ORIENTATION.name: _imu_orientation,
    graph.IMU_ACCELERATION.name: _imu_acceleration,
    graph.CALIBRATION_PRIOR.name: _calibration_prior,
    graph.MOUNTING_TWIST.name: _mounting_twist,
    graph.BONE_LENGTH_PRIOR.name: _bone_length_prior,
    graph.BONE_SYMMETRY.name: _bone_symmetry,
    graph.JOINT_LIMITS.name: _joint_limits,
    graph.POSTURE.name: _posture,
    graph.LEARNED_PRIOR.name: _learned_prior,
    graph.FLOOR_CLEARANCE.name: _floor_clearance,
    graph.CONTACT.name: _contact,
    graph.SMOOTHNESS.name: _smoothness,
}
"""The viewer's series of each family (its ``series``, in units); a family
without one shows its whitened residual per frame (:func:`_generic`)."""


# --------------------------------------------------------------------------
# live frames: the items of one frame, gathered over frames
# --------------------------------------------------------------------------


def items_at(lins: Sequence[Linearization], frame: int) -> list[Linearization]:
    """The items of ``lins`` counted at ``frame``, without their Jacobians
    (what :func:`residuals_at` reads). Items of a family without frames are
    given ``frame`` as their one frame, so that gathered frames each keep
    their own copy."""
    out = []
    for lin in lins:
        n = len(lin.residual)
        if lin.frames.shape[1] == 0:
            sel, frames = np.ones(n, dtype=bool), np.full((n, 1), frame, dtype=np.int64)
        else:
            sel = attributed_frames(lin) == frame
            frames = lin.frames[sel]
        if not np.any(sel):
            continue
        meta = {k: v[sel] if isinstance(v, np.ndarray) and len(v) == n else v for k, v in lin.meta.items()}
        out.append(Linearization.dense(
            lin.family, frames, lin.residual[sel], {},
            imu=None if lin.imu is None else lin.imu[sel], raw=None if lin.raw is None else lin.raw[sel], meta=meta,
        ))
    return out


def _merge_key(lin: Linearization) -> tuple:
    imus = None if lin.imu is None else tuple(np.unique(lin.imu).tolist())
    return lin.family, lin.meta.get("camera"), imus, lin.frames.shape[1], lin.residual.shape[1]


def merge_items(lins: Sequence[Linearization]) -> list[Linearization]:
    """Items of one family (and camera, IMUs) gathered into one linearisation each."""
    groups: dict[tuple, list[Linearization]] = {}
    for lin in lins:
        groups.setdefault(_merge_key(lin), []).append(lin)
    out = []
    for group in groups.values():
        first = group[0]
        meta = {
            k: np.concatenate([g.meta[k] for g in group]) if isinstance(v, np.ndarray) and len(v) == len(first.residual) else v
            for k, v in first.meta.items()
        }
        out.append(Linearization.dense(
            first.family,
            np.concatenate([g.frames for g in group]),
            np.concatenate([g.residual for g in group]),
            {},
            imu=None if first.imu is None else np.concatenate([g.imu for g in group]),
            raw=None if first.raw is None else np.concatenate([g.raw for g in group]),
            meta=meta,
        ))
    return out


def estimate_at(estimate: Estimate, rows) -> Estimate:
    """The estimate of its frames ``rows`` (indices or a slice)."""
    frames = rows
    mount = {k: (v[frames] if np.ndim(v) == 2 else v) for k, v in estimate.imu_mountings.items()}
    heading = {k: np.asarray(v)[frames] for k, v in estimate.imu_heading_offsets.items()}
    clock = {k: np.asarray(v)[frames] for k, v in estimate.imu_clock_offsets.items()}
    clock_sigma = {k: np.asarray(v)[frames] for k, v in estimate.imu_clock_sigmas.items()}
    sigma = None if estimate.keypoint_sigma is None else estimate.keypoint_sigma[frames]
    return dataclasses.replace(
        estimate,
        stamps_ns=estimate.stamps_ns[frames],
        q=estimate.q[frames],
        keypoints=estimate.keypoints[frames],
        imu_mountings=mount,
        imu_heading_offsets=heading,
        keypoint_sigma=sigma,
        imu_clock_offsets=clock,
        imu_clock_sigmas=clock_sigma,
    )


def stack_estimates(estimates: Sequence[Estimate]) -> Estimate:
    """One estimate of the frames of one-frame ``estimates``, with the bone
    lengths of the last."""
    first = estimates[0]
    n = len(estimates)

    def mountings(name: str) -> np.ndarray:
        return np.stack([np.asarray(e.imu_mountings[name], dtype=float).reshape(4) for e in estimates])

    sigma = None if first.keypoint_sigma is None else np.concatenate([e.keypoint_sigma for e in estimates])
    return dataclasses.replace(
        first,
        bone_lengths=estimates[-1].bone_lengths,
        stamps_ns=np.concatenate([e.stamps_ns for e in estimates]),
        q=np.concatenate([e.q for e in estimates]),
        keypoints=np.concatenate([e.keypoints for e in estimates]),
        imu_mountings={k: mountings(k) for k in first.imu_mountings} if n > 1 else first.imu_mountings,
        imu_heading_offsets={
            k: np.concatenate([np.asarray(e.imu_heading_offsets[k]).reshape(1) for e in estimates]) for k in first.imu_heading_offsets
        },
        imu_clock_offsets={
            k: np.concatenate([np.asarray(e.imu_clock_offsets[k]).reshape(1) for e in estimates]) for k in first.imu_clock_offsets
        },
        imu_clock_sigmas={
            k: np.concatenate([np.asarray(e.imu_clock_sigmas[k]).reshape(1) for e in estimates]) for k in first.imu_clock_sigmas
        },
        keypoint_sigma=sigma,
    )


# --------------------------------------------------------------------------
# the estimate's reprojections
# --------------------------------------------------------------------------


def reprojections(
    batch: BodyBatch, cameras: Sequence[FisheyeCamera], config: KeypointConfig = KeypointConfig()
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Where the keypoint factor predicts each keypoint of the N
    configurations of ``batch``: camera name -> (N, 15, 2) pixels [px] (NaN
    where not in front of the camera), with the factor's own head frame and
    projection; also that head frame, (N, 4, 4) T_world_head."""
    hf = head_frame(batch, config.p_headseg_head_m, config.head_frame)
    p_kp = batch.kin.keypoints()
    out = {}
    for camera in cameras:
        T_hc = np.asarray(camera.T_head_cam, dtype=float)
        R_wc = hf.R_world_head @ T_hc[:3, :3]
        t_wc = hf.p_world_head + hf.R_world_head @ T_hc[:3, 3]
        p_cam = np.einsum("nji,nkj->nki", R_wc, p_kp - t_wc[:, None])
        raw, in_front = keypoint_residual(camera.K, camera.D, p_cam, np.zeros(p_cam.shape[:-1] + (2,)), np.zeros(p_cam.shape[:-1]))
        out[camera.name] = np.where(in_front[..., None], raw[..., :2], np.nan)
    return out, lie.make_pose(hf.R_world_head, hf.p_world_head)
