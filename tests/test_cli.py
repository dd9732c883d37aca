"""The command line end to end on small inputs, and its error reporting."""

import json

import numpy as np
import pytest

from egograph.body.model import NQ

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


def test_simulate_the_step_up_with_its_box(tmp_path, capsys):
    out = tmp_path / "step.mcap"
    assert main(["simulate", "step-up", "--out", str(out)]) == 0
    assert len(read_recording(out).scene.boxes) == 1
    assert main(["info", str(out)]) == 0
    assert "scene 1 box(es) to stand on" in capsys.readouterr().out


def test_demo_simulates_smooths_and_scores(tmp_path, capsys):
    argv = ["demo", "--out", str(tmp_path), "--duration", "8", "--iterations", "2", "--no-progress"]
    assert main(argv) == 0
    for name in ("recording.mcap", "motion.bvh", "estimate.mcap", "estimate.bvh"):
        assert (tmp_path / name).is_file(), name
    printed = capsys.readouterr().out
    assert "simulated egovip device" in printed
    assert "2 iterations" in printed and "frames/s" in printed
    for label in ("MPJPE [cm]", "occluded", "outside", "bone orientation", "jitter", "truth's", "IMU mounting", "NGP<0mm"):
        assert label in printed, label
    assert "flatter the estimator" in printed


@pytest.fixture(scope="module")
def smoothed(tmp_path_factory):
    """A small simulated recording and its smoothed estimate (2 iterations), via the CLI."""
    folder = tmp_path_factory.mktemp("smooth")
    rec, est, bvh = folder / "rec.mcap", folder / "est.mcap", folder / "est.bvh"
    assert main(["simulate", "procedural:8", "--seed", "2", "--out", str(rec)]) == 0
    argv = ["smooth", str(rec), "--out", str(est), "--bvh", str(bvh), "--iterations", "2", "--no-progress"]
    assert main(argv) == 0
    return rec, est, bvh


def test_smooth_writes_the_estimate(smoothed):
    rec_path, est_path, bvh_path = smoothed
    rec, out = read_recording(rec_path), read_recording(est_path)
    n = len(rec.keypoints["left"].stamps_ns)
    assert out.estimate is not None and out.estimate.method == "egograph-batch"
    assert out.estimate.q.shape == (n, NQ) and np.isfinite(out.estimate.q).all()
    assert out.estimate.keypoints.shape == (n, 15, 3)
    assert set(out.estimate.imu_mountings) == set(rec.imus)
    # the device streams are carried over, and the truth because the input had it
    assert set(out.keypoints) == set(rec.keypoints) and set(out.imus) == set(rec.imus)
    np.testing.assert_array_equal(out.keypoints["left"].pixels, rec.keypoints["left"].pixels)
    np.testing.assert_array_equal(out.truth.keypoints, rec.truth.keypoints)
    motion = read_bvh(bvh_path, floor=False)
    assert motion.family == "egograph" and motion.num_frames == n


def test_smooth_with_gtsams_elimination_gives_the_same_estimate(smoothed, tmp_path):
    """The same estimate to the default float32 factor's precision (the
    steps' float64 equality is tests/solvers/test_banded.py's): measured
    0.08 mm apart after 2 iterations; a wrong step would be centimetres."""
    from egograph.cli import LINEAR_SOLVERS
    from egograph.solvers import batch

    assert LINEAR_SOLVERS == batch.LINEAR_SOLVERS
    assert batch.BatchConfig().factor_precision == "float32"
    rec_path, est_path, _ = smoothed
    out = tmp_path / "gtsam.mcap"
    argv = ["smooth", str(rec_path), "--out", str(out), "--iterations", "2", "--no-progress", "--linear-solver", "gtsam"]
    assert main(argv) == 0
    ours, reference = read_recording(est_path).estimate, read_recording(out).estimate
    np.testing.assert_allclose(ours.keypoints, reference.keypoints, rtol=0, atol=2e-4)


def test_smooth_without_truth_prints_no_accuracy(tmp_path, capsys):
    from dataclasses import replace

    from egograph.io.mcap import write_recording
    from egograph.sim.profile import load_profile
    from egograph.sim.simulate import load_motion, simulate

    rec = simulate(load_motion("procedural:8"), load_profile(None), seed=4)
    src, out = tmp_path / "device.mcap", tmp_path / "est.mcap"
    write_recording(src, replace(rec, truth=None))
    assert main(["smooth", str(src), "--out", str(out), "--iterations", "1", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "frames/s" in printed and "MPJPE" not in printed
    back = read_recording(out)
    assert back.truth is None and back.estimate is not None


def test_eval_prints_and_writes_json(smoothed, tmp_path, capsys):
    rec_path, est_path, _ = smoothed
    js = tmp_path / "m.json"
    assert main(["eval", str(est_path), "--truth", str(rec_path), "--json", str(js)]) == 0
    printed = capsys.readouterr().out
    assert "MPJPE [cm]" in printed and "NGP<0mm" in printed
    metrics = json.loads(js.read_text())
    assert metrics["method"] == "egograph-batch" and metrics["num_frames"] == 240
    assert 0.0 < metrics["mpjpe_cm"] < 50.0
    assert "imu_offset_end_deg" in metrics and "jitter_truth_mm" in metrics
    assert not list(tmp_path.glob(".m.json.*"))  # no temporary file left beside it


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


def test_eval_needs_an_estimate_and_a_truth(smoothed, capsys):
    rec_path, est_path, _ = smoothed
    assert main(["eval", str(rec_path), "--truth", str(rec_path)]) == 2
    assert "holds no /estimate" in capsys.readouterr().err


def test_physics_refuses_what_it_cannot_run(smoothed, tmp_path, capsys):
    """The library's tests run the stage itself (tests/solvers/test_physics.py);
    here its command's refusals: no estimate, bad windows, output over input."""
    rec_path, est_path, _ = smoothed
    assert main(["physics", str(rec_path), "--out", str(tmp_path / "p.mcap")]) == 2
    assert "holds no /estimate" in capsys.readouterr().err
    assert main(["physics", str(est_path), "--out", str(tmp_path / "p.mcap"), "--window", "10", "--advance", "9"]) == 2
    assert "advance" in capsys.readouterr().err
    assert main(["physics", str(est_path), "--out", str(est_path)]) == 2
    assert main(["physics", str(est_path), "--out", str(tmp_path / "p.mcap"), "--causal", "--window", "10"]) == 2
    assert "--window is the window stage's" in capsys.readouterr().err
    assert not (tmp_path / "p.mcap").exists()


def test_physics_causal_writes_the_per_frame_stage(smoothed, tmp_path, capsys):
    _, est_path, _ = smoothed
    out, report = tmp_path / "p.mcap", tmp_path / "p.json"
    assert main(["physics", str(est_path), "--out", str(out), "--causal", "--report", str(report), "--no-progress"]) == 0
    assert "one QP per frame" in capsys.readouterr().out
    est = read_recording(out).estimate
    assert est.method == "egograph-fixedlag-physics" and np.isfinite(est.q).all()
    r = json.loads(report.read_text())
    assert r["physics_step_median_ms"] > 0 and len(r["contact_forces_n"]) == len(est.stamps_ns)


def test_smooth_with_physics_writes_the_physics_stages_estimate(smoothed, tmp_path, capsys):
    """A 0.4 s recording (one physics window: its NLP builds in about 20 s)."""
    from egograph.io.mcap import write_recording
    from test_fuzz import crop

    short = tmp_path / "short.mcap"
    write_recording(short, crop(read_recording(smoothed[0]), 0.4))
    out = tmp_path / "phys.mcap"
    assert main(["smooth", str(short), "--out", str(out), "--physics", "--iterations", "3", "--no-progress"]) == 0
    assert "then the physics stage (1 windows" in capsys.readouterr().out
    est = read_recording(out).estimate
    assert est.method == "egograph-physics" and est.dynamics is not None and len(est.dynamics.com) == len(est.stamps_ns)
    assert main(["smooth", str(tmp_path), "--out-dir", str(tmp_path / "many"), "--physics"]) == 2
    assert "--physics is for one recording" in capsys.readouterr().err


def test_smooth_refuses_no_workers_before_reading(tmp_path, capsys):
    missing = tmp_path / "never_read.mcap"  # not read: the option is refused first
    assert main(["smooth", str(missing), "--out", str(tmp_path / "est.mcap"), "--workers", "0", "--no-progress"]) == 2
    assert "--workers must be at least 1, got 0" in capsys.readouterr().err


def test_smooth_of_nothing_is_reported(tmp_path, capsys):
    from dataclasses import replace

    from egograph.io.mcap import write_recording
    from egograph.sim.profile import load_profile
    from egograph.sim.simulate import load_motion, simulate

    rec = simulate(load_motion("procedural:8"), load_profile(None), seed=0)
    imu_only = tmp_path / "imu_only.mcap"
    write_recording(imu_only, replace(rec, keypoints={}, headset=None, truth=None))
    assert main(["smooth", str(imu_only), "--out", str(tmp_path / "est.mcap"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("egograph smooth: error:") and "nothing anchors the body" in err
    assert not (tmp_path / "est.mcap").exists()


def test_corrupt_recording_is_reported(tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    assert main(["info", str(bad)]) == 2
    assert "bad.mcap" in capsys.readouterr().err


def test_stream_writes_causal_estimate_stats_and_live_rrd(smoothed, tmp_path, capsys):
    rec_path = smoothed[0]
    out, stats, rrd = tmp_path / "stream.mcap", tmp_path / "stats.json", tmp_path / "stream.rrd"
    argv = ["stream", str(rec_path), "--out", str(out), "--stats", str(stats), "--rrd", str(rrd), "--no-progress"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "latency median" in printed and "MPJPE [cm]" in printed
    est = read_recording(out).estimate
    assert est.method == "egograph-fixedlag" and est.q.shape[1] == NQ
    s = json.loads(stats.read_text())
    assert s["frames"] == len(est.stamps_ns) and s["latency_ms"]["p99"] >= s["latency_ms"]["median"] > 0
    assert s["peak_rss_mb"] > 0 and s["recoveries"] == 0
    assert rrd.stat().st_size > 10_000


def test_stream_with_physics_writes_the_physical_estimate(smoothed, tmp_path, capsys):
    rec_path = smoothed[0]
    out, stats = tmp_path / "stream.mcap", tmp_path / "stats.json"
    assert main(["stream", str(rec_path), "--out", str(out), "--stats", str(stats), "--physics", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "causal physics behind the stream: step median" in printed and "causal physics stage's estimate" in printed
    est = read_recording(out).estimate
    s = json.loads(stats.read_text())
    assert est.method == "egograph-fixedlag-physics" and len(est.stamps_ns) == s["frames"]
    assert s["physics"]["physics_step_p99_ms"] >= s["physics"]["physics_step_median_ms"] > 0


def test_bench_and_report_end_to_end(tmp_path, capsys):
    from egograph.eval import bench
    from egograph.io.bvh import write_bvh
    from egograph.sim.procedural import procedural_motion

    motions = tmp_path / "motions"
    motions.mkdir()
    write_bvh(motions / "d_walk_1.bvh", procedural_motion(duration_s=8.0))
    out = tmp_path / "results.json"
    argv = ["bench", "--motions", str(motions), "--seeds", "0", "--methods", "triangulate,filtered",
            "--sweep-clips", "0", "--jobs", "1", "--out", str(out), "--no-progress"]
    assert main(argv) == 0
    rows = json.loads(out.read_text())
    assert [r["method"] for r in rows] == ["triangulate", "filtered"] and all("error" not in r for r in rows)
    assert "| filtered | 1 |" in out.with_suffix(".md").read_text()
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{bench.README_BEGIN}\n{bench.README_END}\n")
    assert main(["report", str(out), "--readme", str(readme)]) == 0
    assert "| triangulate | 1 |" in readme.read_text()
    capsys.readouterr()
    assert main(["bench", "--motions", str(motions), "--split", "test", "--out", str(out)]) == 2
    assert "holds no clip of the test split" in capsys.readouterr().err


def test_soak_loops_clips_and_writes_stats(tmp_path, capsys):
    from egograph.io.bvh import write_bvh
    from egograph.sim.procedural import procedural_motion

    motions = tmp_path / "motions"
    motions.mkdir()
    write_bvh(motions / "walk.bvh", procedural_motion(duration_s=8.0))
    stats = tmp_path / "soak.json"
    argv = ["soak", "--motions", str(motions), "--hours", str(10.0 / 3600), "--sample-every", "2",
            "--stats", str(stats), "--no-progress"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "soak:" in printed and "0 recoveries" in printed
    s = json.loads(stats.read_text())
    assert s["passes"] == 2 and s["recoveries"] == 0 and len(s["rss_mb"]) >= 5
    assert main(["soak", "--motions", str(tmp_path / "none"), "--no-progress"]) == 2
    assert "not a directory" in capsys.readouterr().err


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--hours", "0"], "--hours must be a positive, finite number, got 0"),
        (["--hours", "-1"], "--hours must be a positive, finite number, got -1"),
        (["--hours", "nan"], "--hours must be a positive, finite number, got nan"),
        (["--hours", "inf"], "--hours must be a positive, finite number, got inf"),
        (["--sample-every", "0"], "--sample-every must be a positive, finite number, got 0"),
        (["--lag", "-0.5"], "--lag must be a positive, finite number, got -0.5"),
        (["--limit", "0"], "--limit must be at least 1, got 0"),
    ],
)
def test_soak_refuses_bad_numbers_before_any_work(tmp_path, capsys, flags, message):
    """Checked before the clips are even looked for (0 h used to report NaN latencies)."""
    assert main(["soak", "--motions", str(tmp_path / "none"), "--no-progress", *flags]) == 2
    err = capsys.readouterr().err
    assert err == f"egograph soak: error: {message}\n"


@pytest.mark.parametrize(
    "content, message",
    [
        ("{not json", "is not a JSON file of bench rows (Expecting property name"),
        (b"\xff\xfe[]", "is not a JSON file of bench rows ("),
        ('{"method": "filtered"}', "expected a list of bench rows, got a JSON object"),
        ("[]", "no bench rows (an empty list)"),
        ('[{"name": "a", "value": 1}, {"name": "b"}]', "row 0 is not a bench row: no 'method'"),
        ('[{"method": "magic", "clip": "c", "motion": "walk", "seed": 0}]', "unknown method 'magic'"),
    ],
)
def test_report_refuses_what_is_not_bench_rows(tmp_path, capsys, content, message):
    from egograph.eval import bench

    results = tmp_path / "results.json"
    results.write_bytes(content if isinstance(content, bytes) else content.encode())
    readme = tmp_path / "README.md"
    text = f"intro\n{bench.README_BEGIN}\nold\n{bench.README_END}\n"
    readme.write_text(text)
    for extra in ([], ["--readme", str(readme)]):
        assert main(["report", str(results), *extra]) == 2
        out, err = capsys.readouterr()
        assert out == "" and err.startswith(f"egograph report: error: {results}") and message in err
        assert err.count("\n") == 1
    assert readme.read_text() == text


def test_simulate_of_an_impossible_duration_is_refused(tmp_path, capsys):
    out = tmp_path / "rec.mcap"
    assert main(["simulate", "procedural:1e12", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err == "egograph simulate: error: motion spec 'procedural:1e12': duration_s must be at most 3600 s (one hour), got 1e+12\n"
    assert not out.exists()


def test_out_of_memory_is_one_line_without_a_traceback(tmp_path, monkeypatch, capsys):
    """Any command: numpy's message says how much the failed allocation asked for."""
    import egograph.sim.simulate

    monkeypatch.setattr(egograph.sim.simulate, "load_motion", lambda spec, **_: np.empty(1 << 55))
    assert main(["simulate", "procedural", "--out", str(tmp_path / "rec.mcap")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("egograph simulate: error: out of memory (Unable to allocate 256. PiB") and err.count("\n") == 1

    def no_size(spec, **_):
        raise MemoryError()

    monkeypatch.setattr(egograph.sim.simulate, "load_motion", no_size)
    assert main(["simulate", "procedural", "--out", str(tmp_path / "rec.mcap")]) == 2
    assert capsys.readouterr().err == "egograph simulate: error: out of memory\n"


def test_simulate_takes_a_bvh_motions_units_and_up(tmp_path, capsys):
    """``--units`` and ``--up`` reach the BVH reader; a procedural motion refuses them."""
    from egograph.body.model import BodyModel
    from egograph.io.bvh import write_bvh
    from egograph.io.retarget import motion_from_body

    T = np.tile(np.eye(4), (30, 1, 1))
    T[:, 2, 3] = 1.0
    bvh = tmp_path / "standing.bvh"
    write_bvh(bvh, motion_from_body(BodyModel.template(), T, np.tile(np.eye(3), (30, 23, 1, 1)), 1 / 30), units="cm", up="z")
    out = tmp_path / "rec.mcap"
    assert main(["simulate", str(bvh), "--units", "m", "--up", "z", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("egograph simulate: error:") and "= 153 m as m" in err and "pass --units cm" in err
    assert main(["simulate", str(bvh), "--units", "cm", "--up", "z", "--out", str(out)]) == 0
    assert read_recording(out).truth.keypoints.shape[0] == 30
    assert main(["simulate", "procedural", "--units", "cm", "--out", str(tmp_path / "p.mcap")]) == 2
    assert "units and up (--units, --up) apply to BVH files" in capsys.readouterr().err
