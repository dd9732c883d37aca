"""``egograph view`` and ``egograph smooth --rrd`` end to end, and their
one-line errors."""

import pytest

from egograph.cli import main
from egograph.viz import entities as ent

from viz.rrd_reader import read_rrd


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("view")
    rec, est, rrd = folder / "rec.mcap", folder / "est.mcap", folder / "smooth.rrd"
    assert main(["simulate", "procedural:8", "--seed", "1", "--out", str(rec)]) == 0
    argv = ["smooth", str(rec), "--out", str(est), "--rrd", str(rrd), "--iterations", "1", "--no-progress"]
    assert main(argv) == 0
    return folder, rec, est, rrd


def test_smooth_writes_the_viewer_recording(files, capsys):
    *_, rrd = files
    entities = read_rrd(rrd)
    assert len(entities[ent.total("keypoints")].rows["scalars"]) == 240
    assert ent.camera("left", "outliers") in entities and ent.TRUTH_KEYPOINTS in entities


def test_view_a_recording_with_and_without_an_estimate(files, capsys):
    folder, rec, est, _ = files
    out = folder / "view.rrd"
    assert main(["view", str(rec), "--estimate", str(est), "--rrd", str(out), "--capsules"]) == 0
    printed = capsys.readouterr().out
    assert "240 frames, estimate egograph-batch and its residuals" in printed
    entities = read_rrd(out)
    assert len(entities[ent.CAPSULES].rows["translations"]) == 240 and "radii" in entities[ent.CAPSULES].static
    own = folder / "own.rrd"  # an estimate file shows its own estimate
    assert main(["view", str(est), "--rrd", str(own)]) == 0
    assert len(read_rrd(own)[ent.BODY].rows["positions"]) == 240
    bare = folder / "bare.rrd"
    assert main(["view", str(rec), "--rrd", str(bare)]) == 0
    entities = read_rrd(bare)
    assert ent.camera("left", "detections") in entities and ent.TRUTH_KEYPOINTS in entities
    assert not entities[ent.BODY].rows and not any(p.startswith(ent.RESIDUALS) for p in entities)


def test_view_of_an_estimate_of_another_recording_is_one_line(files, tmp_path, capsys):
    _, _, est, _ = files
    other = tmp_path / "other.mcap"
    assert main(["simulate", "procedural:9", "--out", str(other)]) == 0
    assert main(["view", str(other), "--estimate", str(est), "--rrd", str(tmp_path / "x.rrd")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("egograph view: error:") and "not the recording's frames" in err
    assert not (tmp_path / "x.rrd").exists()


def test_connect_without_a_viewer_is_one_line(files, capsys):
    _, rec, _, _ = files
    assert main(["view", str(rec), "--connect", "rerun+http://127.0.0.1:9/proxy"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("egograph view: error: no rerun viewer listens at") and "Traceback" not in err
