"""Procedural whole-body motion on egograph's own body, for demos and tests
that must run without ``../shared``.

::

    t --> schedule (C2 windows) -------------> joint-angle channels [rad]
    t --> gait phase --> periodic gait curves --/
    channels --> R_world_pelvis, R_local --> forward kinematics, root at the origin
             --> sole points --> root height (floor) and advance (stance foot)
             --> forward kinematics --> Motion

Content, in this order (times for the default 10 s at height 1.75 m; only
the walking grows with the duration): walking straight ahead (0-1.6 s), a
curved walk turning left by 90 deg (to 4.0 s), slowing to a halt and
bringing the feet together (to 5.1 s), both arms raised above the head and
lowered (to 7.1 s), the right arm raised and lowered (to 8.6 s), and a left
knee raise while standing on the right leg (to 10 s). Parts blend with C2
smootherstep windows; the gait phase itself slows to a halt.

Gait (about 1.1 m/s at 1.75 m, stride period scaled with sqrt(height)): the
sagittal hip, knee and ankle angles are C2 periodic cubic splines of the
gait phase through knots that start from textbook normal walking (heel
strike near phase 0 with the hip flexed ~20 deg, knee flexion ~18 deg in
loading response and ~60 deg in swing, dorsiflexion in late stance, plantar
flexion at push-off, toe-off near 0.62) and were adjusted once, numerically,
so that both feet reach the floor together in double support, the swing
foot clears the floor by 1.5 cm or more and the pelvis moves at a nearly
constant speed (+-10 %). The right leg lags the left by half a cycle. The
pelvis rotates (yaw 4 deg), drops on the swing side (roll 3 deg) and tilts;
the thorax counter-rotates and leans forward slightly; the arms swing
opposite to the legs with elbow flexion; neck and head keep the head level
in the walking direction, looking slightly down.

Floor and feet: each foot has two sole points on its segment (``l_foot``,
which starts at the ankle): the heel under the ankle and the ball under the
``*_foot`` joint, at the heights that make both touch z = 0 in the rest
pose (the sole of :attr:`BodyModel.height`); :func:`sole_points` returns
them. Every frame the root height puts the lowest sole point on the floor (a
soft minimum over the four points, so the lowest floats at most
``SOLE_TAU_M * ln 4`` ~ 4 mm above and never sinks); the vertical bob of
walking follows from the leg geometry. The root advances by minus the
motion of the grounded sole points relative to the root, weighted by how low
each is (and by the right foot alone where the body stands on it: the halt
and the knee raise), so the stance foot does not slide and turns pivot
about it.

World frame: x forward (the initial heading), y left, z up, metres, floor
at z = 0, start above the origin.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel, Kinematics
from egograph.motion import Motion

log = logging.getLogger(__name__)

__all__ = ["procedural_motion", "sole_points", "MIN_DURATION_S", "MAX_DURATION_S"]

MIN_DURATION_S = 8.0
"""Shortest motion [s]: the standing parts take about 5 s, stopping about 1 s."""

MAX_DURATION_S = 3600.0
"""Longest motion [s], one hour, so that a mistyped duration fails at once
instead of exhausting memory (its simulation peaks at 3.5 GB,
docs/decisions.md)."""

# Durations [s] of the standing parts (they share any time the stop leaves over).
_BOTH_ARMS_S, _ONE_ARM_S, _KNEE_RAISE_S = 2.0, 1.6, 1.5
_STRAIGHT_FRACTION = 0.4  # of the walking time, the rest is the curved walk
_SLOW_S, _LOWER_S = 0.6, 0.45  # [s] the gait slows to a halt, then the legs straighten
_HALT_PHASE = 0.76  # left-leg gait phase at the halt: right hip above the right ankle, left foot up
_SETTLE_S = 0.15  # [s] at least, standing between the stop and the arms

SOLE_TAU_M = 0.003
"""Temperature [m] of the soft minimum over sole-point heights."""

_J = sk.JOINT_INDEX

# Walking, sagittal plane: (gait cycle [%], angle [deg]), heel strike near 0. The hip
# angle is also the thigh's angle to the vertical (the pelvis stays upright).
_HIP_FLEXION = (
    (0, 19), (10, 22), (20, 13), (30, 0), (40, -9), (50, -14),
    (60, -9), (70, 9), (80, 24), (90, 22), (100, 19),
)
_KNEE_FLEXION = (
    (0, 1), (10, 18), (20, 19), (30, 10), (40, 9), (50, 18),
    (60, 38), (70, 61), (80, 45), (90, 15), (100, 1),
)
_ANKLE_DORSIFLEXION = (
    (0, 3), (10, -3), (20, 3), (30, 5), (40, 6), (50, 16),
    (60, -10), (70, -8), (80, 3), (90, 1), (100, 3),
)


def _periodic_curve(table: tuple[tuple[float, float], ...]) -> CubicSpline:
    """C2 periodic spline of gait phase in [0, 1) -> angle [rad] through ``table``."""
    x, y = np.array(table, dtype=float).T
    return CubicSpline(x / 100.0, np.radians(y), bc_type="periodic")


_GAIT_CURVES = {
    "hip_flex": _periodic_curve(_HIP_FLEXION),
    "knee_flex": _periodic_curve(_KNEE_FLEXION),
    "ankle_dorsi": _periodic_curve(_ANKLE_DORSIFLEXION),
}


@dataclass(frozen=True)
class _Style:
    """Parameters a seed may vary; the defaults are the unseeded motion of
    the template height. Angles in radians, times in seconds."""

    stride_s: float = 1.15
    gait_scale: float = 0.92
    arm_swing: float = np.radians(15.0)
    turn: float = np.radians(90.0)
    head_pitch: float = np.radians(10.0)
    phase0: float = 0.0

    @classmethod
    def sample(cls, seed: int | None, height: float) -> "_Style":
        """Style of a body of ``height`` [m]: the stride period scales with
        sqrt(height) (equal Froude number), a seed varies the rest a little."""
        d = cls(stride_s=cls.stride_s * np.sqrt(height / sk.TEMPLATE_HEIGHT))
        if seed is None:
            return d
        rng = np.random.default_rng(seed)
        return cls(
            stride_s=d.stride_s * (1 + 0.04 * rng.uniform(-1, 1)),
            gait_scale=d.gait_scale * (1 + 0.05 * rng.uniform(-1, 1)),
            arm_swing=d.arm_swing * (1 + 0.25 * rng.uniform(-1, 1)),
            turn=d.turn * (1 + 0.15 * rng.uniform(-1, 1)),
            head_pitch=d.head_pitch + np.radians(3.0) * rng.uniform(-1, 1),
            phase0=0.1 * rng.uniform(-1, 1),
        )


@dataclass(frozen=True)
class _Schedule:
    """Times [s] of the parts: straight walking from 0, the curved walk from
    ``curve``, stopping from ``stop`` (the gait slows to a halt over
    ``_SLOW_S``, then the legs straighten until ``stand``), then the standing
    parts, each ending where the next starts."""

    curve: float
    stop: float
    halt: float
    stand: float
    both_arms: float
    one_arm: float
    knee_raise: float
    end: float

    @classmethod
    def make(cls, duration_s: float, style: _Style) -> "_Schedule":
        tail = np.array([_BOTH_ARMS_S, _ONE_ARM_S, _KNEE_RAISE_S])
        both_arms = duration_s - tail.sum()
        slow, lower = _SLOW_S, _LOWER_S
        # slowing down advances the phase by half the nominal rate over `slow`
        stop_phase = _HALT_PHASE - 0.5 * slow / style.stride_s
        latest = both_arms - _SETTLE_S - slow - lower
        cycle = np.round(latest / style.stride_s + style.phase0 - stop_phase)
        stop = (cycle + stop_phase - style.phase0) * style.stride_s
        if stop <= 0:
            raise ValueError(f"duration_s {duration_s} leaves no time to walk")
        stand = stop + slow + lower
        # the standing parts share the time left after the stop (up to one stride more)
        tail *= (duration_s - stand - _SETTLE_S) / tail.sum()
        starts = stand + _SETTLE_S + np.concatenate([[0.0], np.cumsum(tail)])
        return cls(_STRAIGHT_FRACTION * stop, stop, stop + slow, stand, *starts)

    def gait_amplitude(self, t: np.ndarray) -> np.ndarray:
        """(T, 2) gait amplitude of the left and right limbs: after the halt the
        right (stance) leg straightens first, then the left foot comes down."""
        right_done = self.halt + 0.6 * (self.stand - self.halt)
        return 1.0 - np.column_stack([_ramp(t, self.halt, self.stand), _ramp(t, self.halt, right_done)])

    def gait_phase(self, t: np.ndarray, style: _Style) -> np.ndarray:
        """(T,) left-leg gait phase [cycles]: nominal rate, slowing to 0 (C2) at ``halt``."""
        return style.phase0 + (t - _ramp_integral(t, self.stop, self.halt)) / style.stride_s


# --------------------------------------------------------------------------
# time profiles
# --------------------------------------------------------------------------


def smootherstep(u: np.ndarray) -> np.ndarray:
    """C2 step from 0 (u <= 0) to 1 (u >= 1): ``6u^5 - 15u^4 + 10u^3``."""
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (u * (6 * u - 15) + 10)


def _ramp(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """0 before ``t0``, 1 after ``t1`` [s], C2 in between."""
    return smootherstep((t - t0) / (t1 - t0))


def _ramp_integral(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """Integral [s] of :func:`_ramp` from before ``t0`` up to ``t``."""
    u = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    return (t1 - t0) * u**4 * (u * (u - 3) + 2.5) + np.maximum(0.0, t - t1)


def _bump(t: np.ndarray, t0: float, t1: float, rise: float) -> np.ndarray:
    """0 outside [t0, t1] [s], 1 from ``t0 + rise`` to ``t1 - rise``, C2."""
    return _ramp(t, t0, t0 + rise) * (1.0 - _ramp(t, t1 - rise, t1))


def _bump_integral(t: np.ndarray, t0: float, t1: float, rise: float) -> np.ndarray:
    """Integral [s] of :func:`_bump` up to ``t`` (``rise`` at most half the span)."""
    return _ramp_integral(t, t0, t0 + rise) - _ramp_integral(t, t1 - rise, t1)


# --------------------------------------------------------------------------
# joint-angle channels [rad], each (T,)
# --------------------------------------------------------------------------

_SIDES = ("l", "r")
_LIMB_CHANNELS = ("hip_flex", "hip_abd", "knee_flex", "ankle_dorsi", "shoulder_flex", "shoulder_abd", "elbow_flex")
_BODY_CHANNELS = ("pelvis_yaw", "pelvis_roll", "pelvis_tilt", "thorax_yaw", "thorax_lean", "head_pitch", "shift")
# Angle channels [rad]: flexion and abduction (away from the midline) positive
# as anatomy names them; `shift` is a common hip roll that moves the pelvis to
# the right over planted feet.
_CHANNELS = tuple(f"{s}_{c}" for s in _SIDES for c in _LIMB_CHANNELS) + _BODY_CHANNELS


def _zero_channels(n: int) -> dict[str, np.ndarray]:
    return {c: np.zeros(n) for c in _CHANNELS}


def _add(ch: dict[str, np.ndarray], weight: np.ndarray, **angles_deg: float) -> None:
    """``ch[name] += weight * radians(angle)`` for each named channel."""
    for name, deg in angles_deg.items():
        ch[name] += weight * np.radians(deg)


def _gait_channels(ch: dict[str, np.ndarray], phase: np.ndarray, amp: np.ndarray, style: _Style) -> None:
    """Walking; ``phase`` (T,) cycles of the left leg, ``amp`` (T, 2) in [0, 1]
    the amplitude of the left and right limbs (the trunk follows their mean)."""
    for i, (side, offset) in enumerate(zip(_SIDES, (0.0, 0.5))):
        phi = np.mod(phase + offset, 1.0)
        for name, curve in _GAIT_CURVES.items():
            ch[f"{side}_{name}"] += amp[:, i] * style.gait_scale * curve(phi)
        c = np.cos(2 * np.pi * phi)
        ch[f"{side}_shoulder_flex"] += amp[:, i] * (np.radians(5.0) - style.arm_swing * c)
        ch[f"{side}_elbow_flex"] += amp[:, i] * np.radians(10.0 - 8.0 * c)
    amp = amp.mean(axis=1)
    a = amp * style.gait_scale
    c, s = np.cos(2 * np.pi * phase), np.sin(2 * np.pi * phase)
    _add(ch, a * c, pelvis_yaw=-4.0, thorax_yaw=3.0)
    _add(ch, a * s, pelvis_roll=3.0)
    _add(ch, a * np.cos(4 * np.pi * phase), pelvis_tilt=1.5)
    _add(ch, amp, thorax_lean=3.0)


def _level_foot(ch: dict[str, np.ndarray], side: str, weight: np.ndarray) -> None:
    """Dorsiflex the ankle so that the foot's pitch (hip - knee + ankle, in the
    sagittal plane) shrinks by the fraction ``weight`` (T,)."""
    pitch = ch[f"{side}_hip_flex"] - ch[f"{side}_knee_flex"] + ch[f"{side}_ankle_dorsi"]
    ch[f"{side}_ankle_dorsi"] -= weight * pitch


def _standing_channels(ch: dict[str, np.ndarray], style: _Style) -> None:
    """Relaxed stance: arms slightly away from the body, head looking down a little."""
    one = np.ones_like(ch["shift"])
    _add(ch, one, l_shoulder_abd=7.0, r_shoulder_abd=7.0, l_elbow_flex=10.0, r_elbow_flex=10.0)
    ch["head_pitch"] += style.head_pitch


def _arm_channels(ch: dict[str, np.ndarray], t: np.ndarray, sched: _Schedule) -> None:
    both = _bump(t, sched.both_arms, sched.one_arm, 0.45 * (sched.one_arm - sched.both_arms))
    _add(ch, both, l_shoulder_flex=165.0, r_shoulder_flex=165.0, l_shoulder_abd=10.0, r_shoulder_abd=10.0)
    _add(ch, both, head_pitch=-20.0)
    one = _bump(t, sched.one_arm, sched.knee_raise, 0.45 * (sched.knee_raise - sched.one_arm))
    _add(ch, one, r_shoulder_flex=150.0, r_shoulder_abd=15.0)


def _weight_shift(t: np.ndarray, sched: _Schedule) -> np.ndarray:
    """(T,) in [0, 1]: how much of the weight has moved onto the right foot."""
    return _bump(t, sched.knee_raise, sched.end, 0.3 * (sched.end - sched.knee_raise))


def _left_unloaded(t: np.ndarray, sched: _Schedule) -> np.ndarray:
    """(T,) in [0, 1]: 1 where only the right foot carries the body (stopping
    step, knee raise), so that the left foot never anchors the root there."""
    halted = _bump(t, sched.halt - 0.15, sched.stand + 0.1, 0.1)  # left foot in the air at the halt
    return np.maximum(halted, _weight_shift(t, sched))


def _knee_raise_channels(ch: dict[str, np.ndarray], t: np.ndarray, sched: _Schedule) -> None:
    """Shift the weight onto the right foot, lift the left knee (foot level),
    put it down, shift back. Hip, knee and ankle of the stance leg change
    together so that its foot stays flat and under the hip."""
    span = sched.end - sched.knee_raise
    shift = _weight_shift(t, sched)
    lift = _bump(t, sched.knee_raise + 0.2 * span, sched.end - 0.2 * span, 0.25 * span)
    _add(ch, shift, shift=4.0, r_hip_flex=2.0, r_knee_flex=4.0, r_ankle_dorsi=2.0)
    _add(ch, lift, l_hip_flex=85.0, l_knee_flex=95.0, l_ankle_dorsi=10.0)
    _add(ch, lift, l_shoulder_abd=12.0, r_shoulder_abd=12.0)


def _heading(t: np.ndarray, sched: _Schedule, style: _Style) -> np.ndarray:
    """(T,) walking direction [rad] about z: over the curved-walk part the turn
    rate rises (C2), stays constant and falls, and integrates to ``style.turn``."""
    rise = 0.25 * (sched.stop - sched.curve)
    turned = _bump_integral(t, sched.curve, sched.stop, rise) / (sched.stop - sched.curve - rise)
    return style.turn * turned


# --------------------------------------------------------------------------
# rotations
# --------------------------------------------------------------------------


def _T(R: np.ndarray) -> np.ndarray:
    return np.swapaxes(R, -1, -2)


def _fraction(R: np.ndarray, k: float) -> np.ndarray:
    """(..., 3, 3) rotation by the fraction ``k`` of each rotation's angle."""
    return lie.so3_exp(k * lie.so3_log(R))


def _limb(flex: np.ndarray, abd: np.ndarray) -> np.ndarray:
    """(T, 3, 3) flexion (forward swing about -y) after abduction (about x)."""
    return lie.rot_y(-flex) @ lie.rot_x(abd)


def _local_rotations(ch: dict[str, np.ndarray], heading: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Channels -> ((T, 3, 3) R_world_pelvis, (T, 23, 3, 3) R_local).

    The legs are expressed in the heading frame (pelvis oscillations
    compensated at the hips) and the head follows the heading.
    """
    n = heading.shape[0]
    R_local = np.broadcast_to(np.eye(3), (n, sk.NUM_BONES, 3, 3)).copy()

    def put(joint: str, R: np.ndarray) -> None:
        R_local[:, _J[joint] - 1] = R

    R_osc = lie.rot_z(ch["pelvis_yaw"]) @ lie.rot_x(ch["pelvis_roll"]) @ lie.rot_y(ch["pelvis_tilt"])
    R_world_pelvis = lie.rot_z(heading) @ R_osc
    for side, sign in zip(_SIDES, (1.0, -1.0)):
        abd = sign * ch[f"{side}_hip_abd"] + ch["shift"]
        put(f"{side}_hip", _T(R_osc) @ _limb(ch[f"{side}_hip_flex"], abd))
        put(f"{side}_knee", lie.rot_y(ch[f"{side}_knee_flex"]))
        put(f"{side}_ankle", lie.rot_y(-ch[f"{side}_ankle_dorsi"]))
        put(f"{side}_shoulder", _limb(ch[f"{side}_shoulder_flex"], sign * ch[f"{side}_shoulder_abd"]))
        put(f"{side}_elbow", lie.rot_y(-ch[f"{side}_elbow_flex"]))

    R_thorax = lie.rot_z(ch["thorax_yaw"]) @ lie.rot_y(ch["thorax_lean"])
    spine = _fraction(_T(R_osc) @ R_thorax, 1.0 / 3.0)
    for joint in ("spine1", "spine2", "spine3"):
        put(joint, spine)
    R_world_spine3 = R_world_pelvis @ spine @ spine @ spine
    R_world_head = lie.rot_z(heading) @ lie.rot_y(ch["head_pitch"])
    neck = _fraction(_T(R_world_spine3) @ R_world_head, 0.5)
    put("neck", neck)
    put("head", neck)
    return R_world_pelvis, R_local


# --------------------------------------------------------------------------
# feet on the floor
# --------------------------------------------------------------------------


def _sole_heights(offsets: np.ndarray) -> tuple[float, float]:
    """Rest heights [m] of the ankle and of the ``*_foot`` joint above the sole
    (the sole of :attr:`BodyModel.height`)."""
    model = BodyModel(offsets)
    p = model.rest_joint_positions()
    sole_z = p[_J["head"], 2] + sk.HEAD_TOP_ABOVE_HEAD_JOINT - model.height
    return float(p[_J["l_ankle"], 2] - sole_z), float(p[_J["l_foot"], 2] - sole_z)


def _soles(p_world_joint: np.ndarray, R_world_seg: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(T, 2, 2, 3) world sole points [m]: [left, right] x [heel, ball]."""
    h_heel, h_ball = _sole_heights(offsets)
    out = []
    for side in _SIDES:
        down = -R_world_seg[:, _J[f"{side}_ankle"], :, 2]  # foot segment starts at the ankle
        heel = p_world_joint[:, _J[f"{side}_ankle"]] + h_heel * down
        ball = p_world_joint[:, _J[f"{side}_foot"]] + h_ball * down
        out.append(np.stack([heel, ball], axis=1))
    return np.stack(out, axis=1)


def sole_points(motion: Motion) -> np.ndarray:
    """(T, 2, 2, 3) sole points [m] of an egograph-skeleton motion, world frame.

    Axis 1 is [left, right], axis 2 [heel, ball]: the points of the foot
    segment that lie on the floor in the rest pose, directly below the
    ankle and below the ``*_foot`` joint (ball of the foot).
    """
    if motion.joint_names != sk.JOINTS:
        raise ValueError(f"motion {motion.name!r} is not on egograph's skeleton")
    return _soles(motion.p_world_joint, motion.R_world_joint, motion.offsets)


def _root_translation(kin0: Kinematics, offsets: np.ndarray, support: np.ndarray) -> np.ndarray:
    """(T, 3) root positions [m] that keep the lowest sole on the floor and the
    grounded soles still, from kinematics computed with the root at the origin.

    ``support`` (T, 2) in (0, 1] scales how much each foot (left, right) may
    anchor the root when both are down (1: as low as the other foot).
    """
    soles = _soles(kin0.p_world_joint, kin0.R_world_seg, offsets).reshape(-1, 4, 3)
    z = soles[..., 2]
    lowest = z.min(axis=1, keepdims=True)
    e = np.exp(-(z - lowest) / SOLE_TAU_M)
    root_z = -(lowest[:, 0] - SOLE_TAU_M * np.log(e.sum(axis=1)))  # soft minimum, <= min
    e = e * np.repeat(support, 2, axis=1)  # [l heel, l ball, r heel, r ball]
    weight = e / e.sum(axis=1, keepdims=True)
    w_mid = 0.5 * (weight[1:] + weight[:-1])
    step = -np.einsum("tp,tpi->ti", w_mid, np.diff(soles[..., :2], axis=0))
    root_xy = np.concatenate([np.zeros((1, 2)), np.cumsum(step, axis=0)])
    return np.column_stack([root_xy, root_z])


# --------------------------------------------------------------------------
# entry point
# --------------------------------------------------------------------------


def procedural_motion(
    duration_s: float = 10.0, fps: float = 30.0, height: float = 1.75, seed: int | None = None
) -> Motion:
    """A deterministic whole-body motion on egograph's template body.

    Args:
        duration_s: length [s], from :data:`MIN_DURATION_S` to :data:`MAX_DURATION_S`.
        fps: frame rate [1/s], finite.
        height: body height [m] (the template scaled uniformly).
        seed: None gives the reference motion; an integer varies cadence,
            gait and arm-swing amplitude, turn angle, head pitch and starting
            gait phase a little (same seed, same motion).

    Returns:
        A :class:`Motion` of ``round(duration_s * fps)`` frames, family
        "egograph", joints ``skeleton.JOINTS``, ``R_world_joint`` = segment
        rotations, world x forward (initial heading), y left, z up, floor z = 0.
    """
    if not math.isfinite(duration_s):
        raise ValueError(f"duration_s must be a finite number of seconds, got {duration_s}")
    if duration_s < MIN_DURATION_S:
        raise ValueError(f"duration_s must be at least {MIN_DURATION_S:g} s, got {duration_s:g}")
    if duration_s > MAX_DURATION_S:
        raise ValueError(f"duration_s must be at most {MAX_DURATION_S:g} s (one hour), got {duration_s:g}")
    if not (fps > 0 and math.isfinite(fps)):
        raise ValueError(f"fps must be positive and finite, got {fps}")
    model = BodyModel.template(height)
    style = _Style.sample(seed, height)
    sched = _Schedule.make(duration_s, style)
    n = int(round(duration_s * fps))
    t = np.arange(n) / fps

    ch = _zero_channels(n)
    _standing_channels(ch, style)
    _gait_channels(ch, sched.gait_phase(t, style), sched.gait_amplitude(t), style)
    _level_foot(ch, "l", _ramp(t, sched.halt - 0.2, sched.halt + 0.2))  # before it comes down
    _arm_channels(ch, t, sched)
    _knee_raise_channels(ch, t, sched)
    heading = _heading(t, sched, style)

    R_world_pelvis, R_local = _local_rotations(ch, heading)
    kin0 = model.forward_kinematics(lie.make_pose(R_world_pelvis, np.zeros(3)), R_local)
    support = np.column_stack([1.0 - 0.999 * _left_unloaded(t, sched), np.ones(n)])
    p_root = _root_translation(kin0, model.offsets, support)
    kin = model.forward_kinematics(lie.make_pose(R_world_pelvis, p_root), R_local)
    log.debug(
        "procedural motion: %d frames, %.1f m walked, heading change %.0f deg",
        n, np.linalg.norm(p_root[-1, :2]), np.degrees(heading[-1]),
    )
    return Motion(
        name="procedural" if seed is None else f"procedural-{seed}",
        family="egograph",
        joint_names=sk.JOINTS,
        parents=sk.PARENTS,
        offsets=np.array(model.offsets),
        end_offsets=np.zeros((sk.NUM_JOINTS, 3)),
        frame_time_s=1.0 / fps,
        p_world_joint=kin.p_world_joint,
        R_world_joint=kin.R_world_seg,
    )
