"""The command line end to end on small inputs, and its error reporting."""

import numpy as np
import pytest

from egograph.cli import main
from egograph.io.bvh import read_bvh
from egograph.io.mcap import read_recording

from conftest import GAITTOOLBOX_DIR, require, shared_clips


def test_simulate_info_and_variant(tmp_path, capsys):
    out = tmp_path / "rec.mcap"
    assert main(["simulate", "procedural:8", "--seed", "3", "--variant", "egovip8", "--out", str(out)]) == 0
    rec = read_recording(out)
    assert len(rec.imus) == 8 and set(rec.keypoints) == {"left", "right"}
    assert main(["info", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "imu l_thigh" in printed and "left/occluded" in printed


def test_demo_writes_motion_and_recording(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--duration", "8"]) == 0
    assert (tmp_path / "recording.mcap").is_file() and (tmp_path / "motion.bvh").is_file()
    assert "simulated egovip device" in capsys.readouterr().out


def test_retarget_shared_clip(tmp_path, capsys):
    clips = shared_clips()
    if not clips:
        pytest.skip("../shared/data/mocap not present")
    out = tmp_path / "body.bvh"
    assert main(["retarget", str(clips[0]), "--out", str(out)]) == 0
    assert read_bvh(out, floor=False).family == "egograph"
    assert "max keypoint error 0.0000 mm" in capsys.readouterr().out


def test_import_gaittoolbox(tmp_path):
    out = tmp_path / "real.mcap"
    assert main(["import-gaittoolbox", str(require(GAITTOOLBOX_DIR)), "--out", str(out)]) == 0
    rec = read_recording(out)
    assert "l_shank" in rec.imus and rec.truth.contacts.shape[1] == 2
    assert np.isnan(rec.truth.keypoints[:, 0]).all()  # no head truth in the real trial


@pytest.mark.parametrize(
    "argv, message",
    [
        (["simulate", "missing.bvh", "--out", "x.mcap"], "not found"),
        (["info", "missing.mcap"], "missing.mcap"),
        (["simulate", "procedural", "--profile", "nope.yaml", "--out", "x.mcap"], "nope.yaml"),
    ],
)
def test_errors_are_one_line_messages(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"egograph {argv[0]}: error:") and message in err and "Traceback" not in err


def test_corrupt_recording_is_reported(tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    assert main(["info", str(bad)]) == 2
    assert "bad.mcap" in capsys.readouterr().err
