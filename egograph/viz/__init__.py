"""The rerun viewer: the body, the sensors, the calibration and every
factor's residual over time (entity tree: :mod:`egograph.viz.entities`).

Offline::

    from egograph.viz import write_rrd
    write_rrd("out.rrd", rec, estimate)

Live (an estimator's loop)::

    with open_viewer(rec.rig, spawn=True) as viewer:
        viewer.log_static(rec)
        for t in ...:
            viewer.log_frame(problem, t, estimate_of_t, linearizations)
"""

from egograph.viz.blueprint import default_blueprint
from egograph.viz.logger import ViewerConfig, ViewerLogger, open_viewer, write_rrd
from egograph.viz.residuals import Residuals, estimate_at, linearize_estimate, residuals_at, state_from_estimate

__all__ = [
    "ViewerConfig",
    "ViewerLogger",
    "Residuals",
    "default_blueprint",
    "estimate_at",
    "linearize_estimate",
    "open_viewer",
    "residuals_at",
    "state_from_estimate",
    "write_rrd",
]
