"""The viewer's default layout, built in code.

::

    +------------------------------+-------------------------------------------+
    | 3D: /world (body, truth,     | tabs: total cost per family | one tab per |
    | headset, frustums, IMUs,     | family (its series, one plot each) |      |
    | floor, scene, forces)        | calibration | contacts | physics          |
    +--------------+---------------+                                           |
    | camera left  | camera right  |                                           |
    +--------------+---------------+-------------------------------------------+
"""

from __future__ import annotations

import rerun.blueprint as rrb

from egograph.recording import Rig
from egograph.viz import entities as ent


def _series_view(path: str) -> rrb.TimeSeriesView:
    # the name below /residuals/<family>/: "whitened", "left/pixel_px"
    return rrb.TimeSeriesView(origin=path, name=path.split("/", 3)[-1])


def default_blueprint(rig: Rig, families: tuple[str, ...] = tuple(ent.FAMILY_SERIES)) -> rrb.Blueprint:
    """3D view, one 2D view per camera, and the residual plots grouped by
    family (``families``: the tabs, in order), calibration and contacts."""
    cameras = tuple(c.name for c in rig.cameras)
    camera_views = [
        rrb.Spatial2DView(
            origin=ent.camera(c.name),
            name=f"camera {c.name}",
            visual_bounds=rrb.VisualBounds2D(x_range=[0.0, float(c.width)], y_range=[0.0, float(c.height)]),
        )
        for c in rig.cameras
    ]
    spatial = rrb.Vertical(
        rrb.Spatial3DView(origin=ent.WORLD, name="3D"),
        rrb.Horizontal(*camera_views) if camera_views else rrb.TextDocumentView(name="no cameras"),
        row_shares=[2.0, 1.0],
    )
    tabs = [rrb.TimeSeriesView(origin=ent.TOTAL, name="total cost")]
    for family in families:
        views = [_series_view(p) for p in ent.family_series_paths(family, cameras)]
        tabs.append(rrb.Grid(*views, name=family))
    calibration = [rrb.TimeSeriesView(origin=ent.mounting(p.name), name=f"mounting {p.name} [deg]") for p in rig.imus]
    calibration += [
        rrb.TimeSeriesView(origin=ent.HEADING, name="heading [deg]"),
        rrb.TimeSeriesView(origin=ent.MOUNTING_ERROR, name="mounting error [deg]"),
        rrb.TimeSeriesView(origin=ent.BONE_LENGTHS, name="bone lengths [m]"),
        rrb.TimeSeriesView(origin=ent.BONE_LENGTH_ERRORS, name="bone length errors [m]"),
    ]
    tabs.append(rrb.Grid(*calibration, name="calibration"))
    tabs.append(
        rrb.Vertical(
            rrb.TimeSeriesView(origin=ent.CONTACTS_ESTIMATE, name="contact weight (estimate)"),
            rrb.TimeSeriesView(origin=ent.CONTACTS_TRUTH, name="contact (truth)"),
            name="contacts",
        )
    )
    tabs.append(
        rrb.Vertical(
            rrb.TimeSeriesView(origin=ent.ROOT_WRENCH, name="residual root wrench [N, N m]"),
            rrb.TimeSeriesView(origin=ent.VERTICAL_FORCE, name="vertical contact force [N]"),
            rrb.TimeSeriesView(origin=ent.TORQUES, name="joint torques [N m]"),
            name="physics",
        )
    )
    return rrb.Blueprint(rrb.Horizontal(spatial, rrb.Tabs(*tabs), column_shares=[3.0, 2.0]))
