"""The benchmark's baseline methods (``../shared/bench/README.md``, methods table).

Each baseline is a module with ``run(rec, config=<Method>Config()) -> Estimate``
whose ``Estimate.method`` is its protocol name; none reads ``rec.truth``
(each strips it before anything else). :data:`BASELINES` maps the protocol
names to those ``run`` functions with their default configuration.

* ``triangulate`` (:mod:`.triangulate`): per-frame two-view triangulation, IK.
* ``filtered`` (:mod:`.filtered`): ``triangulate`` + constant-velocity Kalman
  filter per keypoint + exponential smoothing, IK.
* ``kmeans-calib`` (:mod:`.kmeans_calib`): ``filtered`` + online k-means IMU
  calibration, lower bones from the IMUs (eq. 5.16).
* ``pd-physics``: the chapter 6 control loop on the ``kmeans-calib`` estimate
  (EgoVIP's output, as PhysEgo takes it).
"""

from __future__ import annotations

from collections.abc import Callable

from egograph.eval.baselines import filtered, kmeans_calib, pd_physics, triangulate
from egograph.eval.baselines._common import BaselineError
from egograph.recording import Estimate, Recording

__all__ = ["BASELINES", "BaselineError", "filtered", "kmeans_calib", "pd_physics", "triangulate"]

BASELINES: dict[str, Callable[[Recording], Estimate]] = {
    triangulate.METHOD: triangulate.run,
    filtered.METHOD: filtered.run,
    kmeans_calib.METHOD: kmeans_calib.run,
    pd_physics.METHOD: pd_physics.run,
}
"""Protocol name -> ``run(rec)`` of each baseline, default configuration."""
