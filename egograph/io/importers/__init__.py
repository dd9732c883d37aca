"""Readers for the files a real rig writes, and their assembly into a
:class:`~egograph.recording.Recording` (``egograph import``).

One module per kind of file (keypoint detections, camera calibration, head
trajectory, IMU samples) and :mod:`.rig_file`, which reads the rig file that
names them and puts their streams on one clock.
"""


class ImportFileError(ValueError):
    """A device file cannot be imported; the message names the file and where in it."""
