"""Priors of the 23 bone lengths: toward a template, and left/right symmetry.

::

    lengths (23) --------------------> template prior   (L_b - L0_b) / sigma_b          (23)
    lengths (23) --(left, right)-----> symmetry         (L_left - L_right) / sigma_sym  (9)

Template prior: ``sigma_b = sigma_rel * L0_b + sigma_abs_m`` with ``L0`` the
template's lengths (``BodyModel.template(height).bone_lengths``), the
anthropometric spread of adult segment lengths about a stature-scaled
template (about 10 % of the length, plus 1 cm for the short bones whose
joint centres are hard to place).

Symmetry: one row per pair of :data:`skeleton.LEFT_RIGHT_PAIRS` (bone index
= child joint - 1), the signed difference, whose square is ``|L_left -
L_right|^2``; sigma 5 mm, the asymmetry of healthy adults' long bones.

Both are Gaussian (no robust kernel), role ``lengths`` only; one item each
(N = 1, frames (1, 0)). Units: [m] before whitening. The Jacobians are
constant: ``diag(1 / sigma_b)`` and ``(e_left - e_right) / sigma_sym``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.factors.core import Linearization, custom_factor

SYMMETRY_BONES = np.array([[left - 1, right - 1] for left, right in sk.LEFT_RIGHT_PAIRS], dtype=np.int64)
"""(9, 2) bone indices (left, right) of the symmetric pairs."""


@dataclass(frozen=True)
class BoneLengthConfig:
    """Spread of bone lengths.

    Attributes:
        sigma_rel: template prior sigma as a fraction of the template length [-].
        sigma_abs_m: template prior sigma added to it [m].
        sigma_symmetry_m: sigma of a left/right length difference [m].
    """

    sigma_rel: float = 0.10
    sigma_abs_m: float = 0.01
    sigma_symmetry_m: float = 0.005

    def __post_init__(self) -> None:
        if self.sigma_rel < 0 or self.sigma_abs_m < 0 or not (self.sigma_rel > 0 or self.sigma_abs_m > 0):
            raise ValueError("BoneLengthConfig: sigma_rel, sigma_abs_m must be >= 0 and not both 0")
        if not self.sigma_symmetry_m > 0:
            raise ValueError("BoneLengthConfig.sigma_symmetry_m must be > 0")


def _lengths_2d(lengths: np.ndarray, what: str) -> np.ndarray:
    L = np.asarray(lengths, dtype=float)
    L = L[None] if L.ndim == 1 else L
    if L.ndim != 2 or L.shape[1] != sk.NUM_BONES:
        raise ValueError(f"{what}: expected ({sk.NUM_BONES},) or (N, {sk.NUM_BONES}) lengths, got {np.shape(lengths)}")
    return L


def template_sigmas(template_lengths: np.ndarray, config: BoneLengthConfig) -> np.ndarray:
    """(23,) template prior sigmas [m]."""
    return config.sigma_rel * np.asarray(template_lengths, dtype=float) + config.sigma_abs_m


def bone_length_prior_residual(lengths: np.ndarray, template_lengths: np.ndarray) -> np.ndarray:
    """(N, 23) raw residual [m]: ``lengths - template_lengths``."""
    return _lengths_2d(lengths, "bone_length_prior") - np.asarray(template_lengths, dtype=float)


def bone_symmetry_residual(lengths: np.ndarray) -> np.ndarray:
    """(N, 9) raw residual [m]: ``L_left - L_right`` of each left/right pair."""
    L = _lengths_2d(lengths, "bone_symmetry")
    return L[:, SYMMETRY_BONES[:, 0]] - L[:, SYMMETRY_BONES[:, 1]]


def linearize_bone_length_prior(
    lengths: np.ndarray, template_lengths: np.ndarray, config: BoneLengthConfig
) -> Linearization:
    """Template prior of the bone lengths (23,) [m] toward ``template_lengths`` (23,) [m]."""
    template = np.asarray(template_lengths, dtype=float)
    if template.shape != (sk.NUM_BONES,) or np.any(template <= 0):
        raise ValueError(f"template_lengths must be ({sk.NUM_BONES},) positive lengths, got shape {template.shape}")
    raw = bone_length_prior_residual(lengths, template)
    sig = template_sigmas(template, config)
    n = raw.shape[0]
    J = np.broadcast_to(np.diag(1.0 / sig), (n, sk.NUM_BONES, sk.NUM_BONES)).copy()
    return Linearization.dense("bone_length_prior", np.zeros((n, 0), dtype=np.int64), raw / sig, {"lengths": J}, raw=raw)


def linearize_bone_symmetry(lengths: np.ndarray, config: BoneLengthConfig) -> Linearization:
    """Left/right symmetry of the bone lengths (23,) [m]."""
    raw = bone_symmetry_residual(lengths)
    n, m = raw.shape
    J1 = np.zeros((m, sk.NUM_BONES))
    J1[np.arange(m), SYMMETRY_BONES[:, 0]] = 1.0
    J1[np.arange(m), SYMMETRY_BONES[:, 1]] = -1.0
    J = np.broadcast_to(J1 / config.sigma_symmetry_m, (n, m, sk.NUM_BONES)).copy()
    s = config.sigma_symmetry_m
    return Linearization.dense("bone_symmetry", np.zeros((n, 0), dtype=np.int64), raw / s, {"lengths": J}, raw=raw)


def make_bone_length_prior_factor(template_lengths: np.ndarray, config: BoneLengthConfig):
    """Nonlinear template prior (key: lengths())."""
    template = np.asarray(template_lengths, dtype=float).copy()

    def one(batches, lengths, calib):
        return linearize_bone_length_prior(lengths, template, config)

    # no frame key: the body only carries the lengths custom_factor reads
    return custom_factor(one, BodyModel.from_bone_lengths(template), (), sk.NUM_BONES, uses_lengths=True)


def make_bone_symmetry_factor(config: BoneLengthConfig):
    """Nonlinear left/right symmetry factor (key: lengths())."""

    def one(batches, lengths, calib):
        return linearize_bone_symmetry(lengths, config)

    return custom_factor(one, BodyModel.template(), (), len(SYMMETRY_BONES), uses_lengths=True)
