"""The scene's supports (egograph/recording.py Scene): the floor, and the
top faces of its boxes under points and feet."""

import numpy as np
import pytest

from egograph.recording import BOX_CAPTURE_M, Box, Scene

LOW = Box(center=np.array([1.0, 0.0, 0.1]), half_extents=np.array([0.5, 0.5, 0.1]))  # top 0.2
HIGH = Box(center=np.array([1.0, 0.0, 0.3]), half_extents=np.array([0.2, 0.2, 0.1]))  # on LOW, top 0.4
SCENE = Scene(ground_offset=0.01, boxes=(LOW, HIGH))


@pytest.mark.parametrize(
    "point, support",
    [
        ((0.0, 0.0, 0.05), 0.01),  # beside the boxes: the floor
        ((0.7, 0.3, 0.25), 0.2),  # above the low box
        ((0.7, 0.3, 0.2 - BOX_CAPTURE_M + 0.001), 0.2),  # just within the capture below its top
        ((0.7, 0.3, 0.2 - BOX_CAPTURE_M - 0.001), 0.01),  # deeper: beside it (sides are not supports)
        ((1.0, 0.0, 0.5), 0.4),  # above both: the higher top
        ((1.0, 0.0, 0.3), 0.2),  # in the high box's lower part: on the low one
        ((1.6, 0.0, 0.3), 0.01),  # above the low box's height but outside its footprint
    ],
)
def test_support_under_a_point(point, support):
    assert SCENE.support_offsets(np.array(point)) == pytest.approx(support)
    assert SCENE.support_heights(np.array(point)) == pytest.approx(point[2] - support)


def test_a_foot_stands_on_the_surface_under_its_centre():
    toe_on_top = np.array([[0.55, 0.0, 0.19], [0.45, 0.0, 0.19], [0.35, 0.0, 0.19], [0.25, 0.0, 0.19]])  # centre x 0.4 < 0.5
    np.testing.assert_allclose(SCENE.support_offsets(toe_on_top), [0.2, 0.01, 0.01, 0.01])  # point by point, the toe alone
    feet = np.stack([toe_on_top, toe_on_top + [0.2, 0.0, 0.0]])  # (2, 4, 3): centre outside, then inside
    np.testing.assert_allclose(SCENE.sole_support_offsets(feet), [[0.01] * 4, [0.2] * 4])
    np.testing.assert_allclose(SCENE.sole_support_heights(feet), [[0.18] * 4, [-0.01] * 4])


def test_boxes_need_a_level_floor():
    with pytest.raises(ValueError, match="floor's normal along the world's z"):
        Scene(ground_normal=np.array([0.0, 0.6, 0.8]), boxes=(LOW,))
    tilted = Scene(ground_normal=np.array([0.0, 0.0, 2.0]), ground_offset=0.02)  # no boxes: any normal, normalised
    assert tilted.support_heights(np.array([0.0, 0.0, 0.5])) == pytest.approx(0.49)
