"""Shared helpers of the factor tests: random states and the numerical Jacobian check."""

from __future__ import annotations

import gtsam
import numpy as np

from egograph import keys, lie
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.factors.core import insert_frame


def random_values(rng, frames, body: BodyModel | None = None, imus=(), spread=0.4):
    """Nonlinear values with random configurations of ``frames``, the body's
    bone lengths, and random calibrations of ``imus``."""
    body = body or BodyModel.template()
    values = gtsam.Values()
    for t in frames:
        T = lie.make_pose(lie.so3_exp(rng.normal(size=3) * 0.3), rng.normal(size=3) * 0.2 + [0, 0, 0.95])
        R = lie.so3_exp(rng.normal(size=(sk.NUM_BONES, 3)) * spread)
        insert_frame(values, t, T, R)
    values.insert(keys.lengths(), body.bone_lengths * rng.uniform(0.95, 1.05, sk.NUM_BONES))
    for i in imus:
        values.insert(keys.mounting(i), gtsam.Rot3(lie.so3_exp(rng.normal(size=3) * 0.3)))
        values.insert(keys.heading(i), np.array([rng.normal() * 0.3]))
        values.insert(keys.clock_offset(i), np.array([rng.normal() * 0.02]))
    return values


def numerical_jacobians(factor, values, eps=1e-6):
    """Central differences of the whitened error w.r.t. each key's tangent."""
    out = []
    for key in factor.keys():
        dim = _key_dim(values, key)
        cols = []
        for c in range(dim):
            d = np.zeros(dim)
            d[c] = eps
            plus = _retract_one(values, key, d)
            d[c] = -eps
            minus = _retract_one(values, key, d)
            cols.append((factor.whitenedError(plus) - factor.whitenedError(minus)) / (2 * eps))
        out.append(np.stack(cols, axis=1))
    return out


def _key_dim(values, key):
    vv = values.zeroVectors()
    return vv.at(key).shape[0]


def _retract_one(values, key, delta):
    vv = gtsam.VectorValues()
    vv.insert(key, delta)
    return values.retract(vv)


def assert_factor_jacobians(factor, values, atol=1e-6):
    """The factor's analytic Jacobians (via GTSAM's linearize) equal numerical ones."""
    lin = factor.linearize(values)
    A, b = lin.jacobian()
    np.testing.assert_allclose(-b, factor.whitenedError(values), atol=1e-9)
    numeric = np.concatenate(numerical_jacobians(factor, values), axis=1)
    np.testing.assert_allclose(A, numeric, atol=atol, rtol=1e-5)
