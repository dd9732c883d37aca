"""Training the prior: recordings simulated from mocap as the estimator sees
them, the truth's joint rotations as targets.

::

    clip (BVH) --(mirrored)--> simulate(profile, seed) --> Problem --prior_inputs--> X (T, D)
                                                 '--> truth R_world_seg --> R_local (T, 23, 3, 3) = Y

Every clip is simulated ``reps`` times as it is and ``reps`` times mirrored
left/right (:func:`mirrored_motion`), each with its own seed, so the
network meets the simulator's visibility, noise, outliers, mountings and
heading errors, never the truth. Every ``VALIDATION_EVERY``-th clip (sorted
by name) is held out: its frames give the validation curve and the
uncertainty's calibration (:func:`calibration`). The last epoch is kept: the
validation NLL of the GRU is lowest after the first epoch and rises while
its mean keeps nearing the truth (heavier tails than its sigmas say,
``docs/decisions.md``), so the NLL would keep a worse mean.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.io.retarget import motion_from_body, retarget
from egograph.motion import Motion
from egograph.prior import features, network
from egograph.recording import Recording
from egograph.sim.profile import SensorProfile
from egograph.sim.simulate import load_motion, simulate
from egograph.solvers.problem import build_problem

log = logging.getLogger(__name__)

VALIDATION_EVERY = 10
_MIRROR = np.diag([1.0, -1.0, 1.0])  # the body's sagittal plane (segment frames: x forward, y left)
MIRRORED_JOINT = tuple(
    sk.JOINT_INDEX[("r_" + n[2:]) if n.startswith("l_") else ("l_" + n[2:]) if n.startswith("r_") else n] for n in sk.JOINTS
)
"""Each joint's left/right counterpart (itself on the midline)."""


@dataclass(frozen=True)
class TrainingConfig:
    """Attributes:
    reps: simulations per clip and mirroring (each its own seed).
    seed: seeds the simulations, the order of the batches and torch's initial weights.
    epochs, batch_size, learning_rate, weight_decay: Adam's schedule
        (the learning rate decays by a cosine to 5 % over the epochs).
    architectures: the ensemble's networks, each trained alone on the same data.
    workers: simulation processes (0: one per core).
    perturb: each simulation draws its own detector noise, outlier rate
        and IMU mounting range (:func:`perturbed_profile`), so that the
        network meets more than the one profile's device.
    """

    reps: int = 2
    seed: int = 0
    epochs: int = 12
    batch_size: int = 512
    learning_rate: float = 1e-3
    weight_decay: float = 1e-4
    architectures: tuple[network.Architecture, ...] = network.ENSEMBLE
    workers: int = 0
    perturb: bool = False
    progress: bool = True

    def __post_init__(self):
        if self.reps < 1 or self.epochs < 1 or self.batch_size < 1 or self.workers < 0:
            raise ValueError(f"TrainingConfig: reps, epochs and batch_size must be >= 1 and workers >= 0 "
                             f"(got {self.reps}, {self.epochs}, {self.batch_size}, {self.workers})")  # fmt: skip
        if not self.architectures:
            raise ValueError("TrainingConfig: architectures must name at least one network")
        if not self.learning_rate > 0 or self.weight_decay < 0:
            raise ValueError("TrainingConfig: learning_rate must be > 0 and weight_decay >= 0")


def clips_in(directory: Path) -> list[Path]:
    """The BVH clips (``.bvh``, ``.bvh.gz``) of ``directory``, sorted."""
    clips = sorted(p for p in Path(directory).iterdir() if p.name.lower().endswith((".bvh", ".bvh.gz")))
    if not clips:
        raise FileNotFoundError(f"no .bvh or .bvh.gz clips in {directory}")
    return clips


def split_clips(clips: list[Path]) -> tuple[list[Path], list[Path]]:
    """(training, validation): every :data:`VALIDATION_EVERY`-th clip held out
    (the last one where there are fewer)."""
    if len(clips) < 2:
        raise ValueError(f"training needs at least 2 clips (one is held out for validation), got {len(clips)}")
    val = clips[VALIDATION_EVERY // 2 :: VALIDATION_EVERY] or clips[-1:]
    return [c for c in clips if c not in val], val


def mirrored_motion(motion: Motion) -> Motion:
    """The motion reflected in the body's sagittal plane, left and right
    swapped, on egograph's own skeleton: ``R' = M R M``, ``p' = M p`` with
    ``M = diag(1, -1, 1)`` applied to the world and every segment frame, and
    joint ``j`` taking the motion of its counterpart."""
    ret = retarget(motion)
    idx = np.array(MIRRORED_JOINT)
    offsets = np.einsum("ij,kj->ki", _MIRROR, ret.body.offsets[idx])
    body = BodyModel(offsets, ret.body.total_mass)
    T = ret.T_world_pelvis.copy()
    T[:, :3, :3] = _MIRROR @ ret.T_world_pelvis[:, :3, :3] @ _MIRROR
    T[:, :3, 3] = ret.T_world_pelvis[:, :3, 3] @ _MIRROR
    R_local = _MIRROR @ ret.R_local[:, idx[1:] - 1] @ _MIRROR
    return motion_from_body(body, T, R_local, motion.frame_time_s, name=motion.name + "-mirrored")


def truth_joint_rotations(rec: Recording, stamps_ns: np.ndarray) -> np.ndarray:
    """(T, 23, 3, 3) the truth's joint rotations ``R_world_seg[parent]^T
    R_world_seg[j]`` at ``stamps_ns`` (each a truth stamp)."""
    truth = rec.truth
    rows = np.searchsorted(truth.stamps_ns, stamps_ns)
    if np.any(rows >= len(truth.stamps_ns)) or np.any(truth.stamps_ns[np.minimum(rows, len(truth.stamps_ns) - 1)] != stamps_ns):
        raise ValueError("frames without a truth stamp")
    R = lie.quat_to_matrix(truth.q_world_segment[rows])
    parents = np.array(sk.PARENTS[1:])
    return np.swapaxes(R[:, parents], -1, -2) @ R[:, 1:]


def clip_examples(path: Path, profile: SensorProfile, seed: int, mirror: bool) -> tuple[np.ndarray, np.ndarray]:
    """One simulated recording of a clip: inputs (T, D) float32 and target
    joint rotations (T, 23, 3, 3) float32."""
    motion = load_motion(str(path))
    if mirror:
        motion = mirrored_motion(motion)
    rec = simulate(motion, profile, seed)
    problem = build_problem(rec)
    return features.prior_inputs(problem), truth_joint_rotations(rec, problem.stamps_ns).astype(np.float32)


def perturbed_profile(profile: SensorProfile, seed: int) -> SensorProfile:
    """``profile`` with the pixel noise scaled by U(0.5, 2.5), the outlier
    rate U(0, 0.15) and the IMU mountings up to U(10, 35) deg off, drawn
    from ``seed`` (the benchmark's robustness sweeps span these)."""
    rng = np.random.default_rng(seed)
    detections = dataclasses.replace(profile.detections, pixel_sigma=profile.detections.pixel_sigma * rng.uniform(0.5, 2.5),
                                     outlier_rate=rng.uniform(0.0, 0.15))  # fmt: skip
    imus = dataclasses.replace(profile.imus, mounting_offset_deg=(0.0, rng.uniform(10.0, 35.0)))
    return dataclasses.replace(profile, detections=detections, imus=imus)


def _examples_job(item) -> tuple[np.ndarray, np.ndarray] | str:
    """:func:`clip_examples`, or why the clip cannot be read or simulated."""
    path, profile, seed, mirror = item
    try:
        return clip_examples(path, profile, seed, mirror)
    except (ValueError, OSError, EOFError) as exc:  # BvhError, a too short or implausible clip, an unreadable file
        return f"{type(exc).__name__}: {exc}"


def dataset(
    clips: list[Path], profile: SensorProfile, config: TrainingConfig, offset: int = 0
) -> tuple[np.ndarray, np.ndarray, dict[str, str]]:
    """The stacked examples of ``clips`` (every mirroring and rep), simulated
    on ``config.workers`` processes, and the clips left out (name -> why:
    a malformed or implausible file is skipped with a warning, not fatal to
    a training over hundreds). ValueError when no clip is left."""
    from egograph.workers import available_cores, fork_pool

    jobs = [(c, profile, config.seed * 100_000 + offset + 4 * i * config.reps + 2 * r + int(m), m)
            for i, c in enumerate(clips) for m in (False, True) for r in range(config.reps)]  # fmt: skip
    if config.perturb:
        jobs = [(c, perturbed_profile(p, seed + 7_000_000), seed, m) for c, p, seed, m in jobs]
    workers = config.workers or available_cores()
    bar = dict(total=len(jobs), desc="simulating", disable=not config.progress)
    if workers == 1:
        parts = [_examples_job(job) for job in tqdm(jobs, **bar)]
    else:
        with fork_pool(workers) as pool:
            parts = list(tqdm(pool.imap(_examples_job, jobs), **bar))
    skipped = {job[0].name: part for job, part in zip(jobs, parts) if isinstance(part, str)}
    for name, why in skipped.items():
        log.warning("training clip %s left out: %s", name, why)
    kept = [p for job, p in zip(jobs, parts) if job[0].name not in skipped]
    if not kept:
        raise ValueError(f"none of the {len(clips)} clips could be simulated (first: {next(iter(skipped.values()))})")
    return np.concatenate([p[0] for p in kept]), np.concatenate([p[1] for p in kept]), skipped


def train(motions: Path, profile: SensorProfile, config: TrainingConfig = TrainingConfig()) -> tuple[dict, dict]:
    """Train the prior on the clips of ``motions``; returns the checkpoint
    (:func:`~egograph.prior.network.checkpoint_of`) and a report (losses
    per epoch, calibration on the validation clips, data, time)."""
    started = time.monotonic()
    train_clips, val_clips = split_clips(clips_in(motions))
    X, Y, skipped = dataset(train_clips, profile, config)
    Xv, Yv, skipped_val = dataset(val_clips, profile, config, offset=50_000)
    skipped.update(skipped_val)
    log.info("prior data: %d training frames (%d clips), %d validation frames (%d clips)", len(X), len(train_clips), len(Xv), len(val_clips))
    models, histories, calibrations = [], [], []
    for arch in config.architectures:
        model, history = fit(X, Y, Xv, Yv, arch, config)
        models.append(model)
        histories.append(history)
        calibrations.append(calibration(network.PosePrior.from_state(network.checkpoint_of([model], [arch], {})), Xv, Yv))
    meta = {"clips": [c.name for c in train_clips if c.name not in skipped],
            "validation_clips": [c.name for c in val_clips if c.name not in skipped], "skipped_clips": skipped,
            "profile": profile.name, "config": {k: v for k, v in vars(config).items() if k != "architectures"}}  # fmt: skip
    checkpoint = network.checkpoint_of(models, config.architectures, meta)
    prior = network.PosePrior.from_state(checkpoint)
    report = {
        "training_frames": int(len(X)), "validation_frames": int(len(Xv)), "skipped_clips": skipped,
        "networks": [{"architecture": a.as_dict(), "history": h, "calibration": c}
                     for a, h, c in zip(config.architectures, histories, calibrations)],
        "calibration": calibration(prior, Xv, Yv), "seconds": time.monotonic() - started,
    }  # fmt: skip
    return checkpoint, report


def fit(
    X: np.ndarray, Y: np.ndarray, Xv: np.ndarray, Yv: np.ndarray, arch: network.Architecture, config: TrainingConfig
) -> tuple[object, list[dict]]:
    """The torch model of ``arch`` trained on inputs ``X`` (N, D)
    and target rotations ``Y`` (N, 23, 3, 3) (AdamW, cosine decay, seeded),
    and its history: per epoch the training NLL and the validation NLL and
    mean angle [deg] on ``Xv``, ``Yv``. The last epoch's weights are kept."""
    import torch

    torch.manual_seed(config.seed)
    model = network.torch_model(arch)
    mean, std = X.mean(axis=0), X.std(axis=0)
    model.input_mean.copy_(torch.from_numpy(mean))
    model.input_std.copy_(torch.from_numpy(np.where(std > 1e-6, std, 1.0).astype(np.float32)))
    opt = torch.optim.AdamW(model.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, config.epochs, eta_min=0.05 * config.learning_rate)
    Xt, Yt = torch.from_numpy(X), torch.from_numpy(Y)
    Xvt, Yvt = torch.from_numpy(Xv), torch.from_numpy(Yv)
    gen = torch.Generator().manual_seed(config.seed)
    history = []
    for epoch in tqdm(range(config.epochs), desc=f"training the {arch.kind}", disable=not config.progress):
        model.train()
        order, total = torch.randperm(len(Xt), generator=gen), 0.0
        for start in range(0, len(order), config.batch_size):
            b = order[start : start + config.batch_size]
            mu, log_var = model(Xt[b])
            loss = network.nll(mu, log_var, Yt[b])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(b)
        sched.step()
        model.eval()
        with torch.no_grad():
            mu, log_var = model(Xvt)
            val = float(network.nll(mu, log_var, Yvt))
            angle = float(torch.rad2deg(network.tangent_error(mu, Yvt).norm(dim=-1)).mean())
        history.append({"epoch": epoch + 1, "train_nll": total / len(Xt), "validation_nll": val, "validation_angle_deg": angle})
        log.info("%s epoch %d: train NLL %.4f, validation NLL %.4f, angle %.2f deg", arch.kind, epoch + 1, total / len(Xt), val, angle)
    return model, history


def calibration(prior: network.PosePrior, X: np.ndarray, Y: np.ndarray) -> dict:
    """Share [%] of the truth's tangent errors within 1 and 2 predicted sigmas
    per axis (Gaussian: 68.3 and 95.4), and the mean angle [deg] of the
    predicted rotations from the truth, over every joint and over the limbs."""
    R_mean, sigma = prior.predict(X)
    e = lie.so3_log(np.swapaxes(R_mean, -1, -2) @ Y.astype(float))
    z = np.abs(e) / sigma
    limbs = [sk.JOINT_INDEX[n] - 1 for n in ("l_hip", "r_hip", "l_knee", "r_knee", "l_shoulder", "r_shoulder", "l_elbow", "r_elbow")]
    return {
        "within_1sigma_pct": float(100 * np.mean(z <= 1)), "within_2sigma_pct": float(100 * np.mean(z <= 2)),
        "limbs_within_1sigma_pct": float(100 * np.mean(z[:, limbs] <= 1)),
        "limbs_within_2sigma_pct": float(100 * np.mean(z[:, limbs] <= 2)),
        "angle_deg": float(np.degrees(np.linalg.norm(e, axis=-1)).mean()),
        "limbs_angle_deg": float(np.degrees(np.linalg.norm(e[:, limbs], axis=-1)).mean()),
    }  # fmt: skip
