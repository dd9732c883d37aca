"""The banded normal equations equal the dense ones, for random tiles and for
every family of a real recording's linearisation."""

from __future__ import annotations

import numpy as np
import pytest

from egograph.body.model import NV
from egograph.factors.core import ROLE_DIMS, Linearization, Tiles, row_groups
from egograph.solvers.normal_equations import Layout, assemble, predicted_decrease


def dense_system(lins: list[Linearization], layout: Layout) -> tuple[np.ndarray, np.ndarray]:
    """G = J^T J and g = -J^T r over every unknown, from the dense Jacobians."""
    T, S = layout.num_frames, layout.num_static
    dim = T * NV + S
    G, g = np.zeros((dim, dim)), np.zeros(dim)
    for lin in lins:
        n, m = lin.residual.shape
        J = np.zeros((n, m, dim))
        for role, Jr in lin.jacobians.items():
            if role.startswith("frame"):
                for i in range(n):
                    t = lin.frames[i, int(role[-1])]
                    J[i, :, t * NV:(t + 1) * NV] += Jr[i]
            elif role == "lengths":
                J[:, :, T * NV:T * NV + ROLE_DIMS[role]] += Jr
            elif role == "headset_clock":
                J[:, :, T * NV + layout.headset_clock_column] += Jr[:, :, 0]
            else:
                for i in range(n):
                    o = T * NV + layout.imu_offset(int(lin.imu[i]))
                    J[i, :, o:o + ROLE_DIMS["calibration"]] += Jr[i]
        G += np.einsum("nmi,nmj->ij", J, J)
        g -= np.einsum("nmi,nm->i", J, lin.residual)
    return G, g


def banded_to_dense(system, layout: Layout) -> tuple[np.ndarray, np.ndarray]:
    T, S = layout.num_frames, layout.num_static
    dim = T * NV + S
    G = np.zeros((dim, dim))
    for t in range(T):
        for k in range(3):
            if t + k < T:
                block = system.band[t, k]
                G[t * NV:(t + 1) * NV, (t + k) * NV:(t + k + 1) * NV] = block
                if k:
                    G[(t + k) * NV:(t + k + 1) * NV, t * NV:(t + 1) * NV] = block.T
        G[t * NV:(t + 1) * NV, T * NV:] = system.border[t]
        G[T * NV:, t * NV:(t + 1) * NV] = system.border[t].T
    G[T * NV:, T * NV:] = system.corner
    return G, np.concatenate([system.g_frames.reshape(-1), system.g_static])


def random_lin(rng, family, roles, frames, rows=6, groups=None, imu=None, sparse=0.7):
    n = len(frames)
    jac = {}
    for r in roles:
        J = rng.normal(size=(n, rows, ROLE_DIMS[r]))
        J *= rng.random(J.shape[1:])[None] > sparse  # a fixed pattern of zeros, as a family's structure
        jac[r] = J
    return Linearization.dense(family, frames, rng.normal(size=(n, rows)), jac, groups=groups, imu=imu)


def test_random_tiles_give_the_dense_normal_equations():
    rng = np.random.default_rng(0)
    layout = Layout(num_frames=6, num_imus=2)
    triples = np.array([[0, 1, 2], [1, 2, 3], [0, 1, 2], [3, 4, 5]])  # one set of frames twice
    lins = [
        random_lin(rng, "wide", ["frame0", "frame1", "frame2", "lengths", "calibration"], triples,
                   groups=row_groups(6, 2), imu=np.array([0, 1, 1, 0])),
        random_lin(rng, "backwards", ["frame0", "frame1"], np.array([[3, 1], [5, 5]]), rows=4),  # roles out of order, equal
        random_lin(rng, "unary", ["frame0", "calibration"], np.array([[4], [4]]), groups=np.array([[0, 2, -1], [1, 3, 4]]),
                   imu=np.array([1, 1])),
        random_lin(rng, "static", ["lengths", "calibration"], np.zeros((3, 0), dtype=np.int64), imu=np.array([0, 1, 0])),
    ]
    system = assemble(lins, layout)
    G, g = dense_system(lins, layout)
    Gb, gb = banded_to_dense(system, layout)
    np.testing.assert_allclose(Gb, G, rtol=0, atol=1e-10)
    np.testing.assert_allclose(gb, g, rtol=0, atol=1e-10)
    assert system.cost == pytest.approx(sum(0.5 * np.sum(lin.residual**2) for lin in lins))
    # a damped step's predicted decrease is the linearised cost's
    damping = (rng.random((6, NV)) + 0.1, rng.random(layout.num_static) + 0.1)
    D = np.concatenate([damping[0].reshape(-1), damping[1]])
    dx = np.linalg.solve(G + np.diag(D), g)
    predicted = predicted_decrease(system, dx[:6 * NV].reshape(6, NV), dx[6 * NV:], damping)
    assert predicted == pytest.approx(g @ dx - 0.5 * dx @ G @ dx, rel=1e-10)


def test_tiles_are_exact_and_drop_zero_columns():
    rng = np.random.default_rng(1)
    J = np.zeros((3, 4, NV))
    J[:, :2, [0, 4, 9]] = rng.normal(size=(3, 2, 3))  # the first group uses three columns
    J[:, 2:, 10:30] = rng.normal(size=(3, 2, 20))
    lin = Linearization.dense("x", np.zeros((3, 1), dtype=np.int64), rng.normal(size=(3, 4)), {"frame0": J}, groups=row_groups(4, 2))
    tiles = lin.tiles["frame0"]
    assert tiles.cols.shape == (2, 20) and tiles.cols[0, :3].tolist() == [0, 4, 9] and np.all(tiles.cols[0, 3:] == -1)
    np.testing.assert_array_equal(lin.jacobians["frame0"], J)


def test_an_item_wider_than_the_band_is_refused():
    rng = np.random.default_rng(2)
    lin = random_lin(rng, "far", ["frame0", "frame1"], np.array([[0, 3]]))
    with pytest.raises(ValueError, match="far: an item spans frames 3 apart"):
        assemble([lin], Layout(4, 0))


def test_every_family_of_a_real_recording_gives_the_dense_normal_equations(real_lins):
    lins, layout = real_lins
    assert {"keypoints", "smoothness", "contact", "imu_acceleration", "imu_orientation", "posture"} <= {lin.family for lin in lins}
    G, g = dense_system(lins, layout)
    Gb, gb = banded_to_dense(assemble(lins, layout), layout)
    scale = np.abs(G).max()
    np.testing.assert_allclose(Gb, G, rtol=0, atol=1e-11 * scale)
    np.testing.assert_allclose(gb, g, rtol=0, atol=1e-11 * np.abs(g).max())


def test_a_reused_system_is_overwritten_not_added_to(real_lins):
    lins, layout = real_lins
    first = assemble(lins, layout)
    again = assemble(lins[:1], layout, reuse=first)
    assert again.band is first.band  # the arrays are reused ...
    fresh = assemble(lins[:1], layout)
    for a, b in zip(banded_to_dense(again, layout), banded_to_dense(fresh, layout)):
        np.testing.assert_array_equal(a, b)  # ... and hold only the new system
    other = assemble(lins, Layout(layout.num_frames + 1, layout.num_imus), reuse=fresh)
    assert other.band.shape[0] == layout.num_frames + 1  # another layout gets its own arrays


def test_smoothness_tiles_are_its_three_by_three_blocks(real_lins):
    lins, _ = real_lins
    smooth = next(lin for lin in lins if lin.family == "smoothness")
    assert smooth.groups.shape == (NV // 3, 3)
    for role in ("frame0", "frame1", "frame2"):
        tiles = smooth.tiles[role]
        assert isinstance(tiles, Tiles) and tiles.values.shape[1:] == (NV // 3, 3, 3)
