"""``egograph smooth DIR_OR_GLOB --out-dir OUT``: many recordings, each its
own task, on forked processes or a local Ray instance."""

from __future__ import annotations

import json

import numpy as np
import pytest

from egograph import smooth_many as sm
from egograph.cli import main
from egograph.io.mcap import read_recording


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("many")
    for seed in (1, 2):
        assert main(["simulate", "procedural:8", "--seed", str(seed), "--out", str(folder / f"walk{seed}.mcap")]) == 0
    (folder / "broken.mcap").write_bytes(b"not an mcap file")
    return folder


def _summary(out):
    return json.loads((out / sm.SUMMARY_NAME).read_text())


def test_a_directory_smooths_with_its_failures_listed_and_resumes(inputs, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["smooth", str(inputs), "--out-dir", str(out), "--iterations", "2", "--no-progress"]
    assert main(argv) == 1  # one recording failed
    printed = capsys.readouterr().out
    assert "failed: " in printed and "broken.mcap" in printed and "2 smoothed" in printed
    summary = _summary(out)
    status = {r["recording"].rsplit("/", 1)[-1]: r["status"] for r in summary["rows"]}
    assert status == {"broken.mcap": "failed", "walk1.mcap": "done", "walk2.mcap": "done"}
    assert read_recording(out / "walk1.mcap").estimate is not None
    assert not (out / "broken.mcap").exists()
    before = (out / "walk1.mcap").stat().st_mtime_ns
    assert main(argv) == 1
    assert "0 smoothed, 2 skipped" in capsys.readouterr().out
    assert (out / "walk1.mcap").stat().st_mtime_ns == before and _summary(out)["skipped"] == 2


def test_outputs_never_replace_inputs_and_never_share_a_name(inputs, tmp_path):
    with pytest.raises(sm.SmoothManyError, match="would be the input itself"):
        sm.plan(sm.find_recordings(str(inputs)), inputs)
    other = tmp_path / "other"
    other.mkdir()
    (other / "walk1.mcap").write_bytes(b"")
    with pytest.raises(sm.SmoothManyError, match="would both write"):
        sm.plan([inputs / "walk1.mcap", other / "walk1.mcap"], tmp_path / "out")
    with pytest.raises(sm.SmoothManyError, match="no .mcap recordings"):
        sm.find_recordings(str(tmp_path / "*.nothing"))


def test_one_recording_takes_out_and_many_take_out_dir(inputs, tmp_path, capsys):
    assert main(["smooth", str(inputs), "--out", str(tmp_path / "x.mcap")]) != 0
    assert "with --out-dir" in capsys.readouterr().err
    assert main(["smooth", str(inputs / "walk1.mcap"), "--out", str(tmp_path / "x.mcap"), "--executor", "ray"]) != 0
    assert "for many recordings" in capsys.readouterr().err
    assert main(["smooth", str(inputs), "--out-dir", str(tmp_path / "o"), "--force"]) != 0
    assert "never write over an input" in capsys.readouterr().err


def test_the_reader_options_reach_each_recording(inputs, tmp_path):
    """--max-head-distance reaches every task: a bound no head pose meets refuses each recording."""
    jobs = sm.plan(sm.find_recordings(str(inputs / "walk*.mcap")), tmp_path / "out", iterations=1,
                   max_head_distance_m=1e-6)
    summary = sm.smooth_many(jobs, tmp_path / "out", workers=1, progress=False)
    assert summary["failed"] == 2 and all("head" in r["error"] for r in summary["rows"])


def test_a_directory_smooths_on_a_local_ray_instance_as_on_processes(inputs, tmp_path):
    pytest.importorskip("ray", reason="the egograph[ray] extra is not installed")
    jobs = sm.plan(sm.find_recordings(str(inputs / "walk*.mcap")), tmp_path / "ray", iterations=2)
    summary = sm.smooth_many(jobs, tmp_path / "ray", executor="ray", workers=2, progress=False)
    assert summary["executor"] == "ray" and summary["done"] == 2 and summary["failed"] == 0
    local = sm.plan(sm.find_recordings(str(inputs / "walk*.mcap")), tmp_path / "local", iterations=2)
    assert sm.smooth_many(local, tmp_path / "local", executor="local", workers=2, progress=False)["done"] == 2
    for job, twin in zip(jobs, local):
        np.testing.assert_array_equal(read_recording(job.output).estimate.q, read_recording(twin.output).estimate.q)
