"""The benchmark runner: tasks, rows, sweeps, summary and README section."""

import json

import numpy as np
import pytest

from egograph.eval import bench
from egograph.io.bvh import write_bvh
from egograph.sim.procedural import procedural_motion
from egograph.sim.profile import load_profile


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    path = tmp_path_factory.mktemp("motions") / "dataset-9_walk_normal_001.bvh"
    write_bvh(path, procedural_motion(duration_s=8.0))
    return path


def test_tasks_cover_clips_seeds_methods_and_sweeps(clip):
    tasks = bench.bench_tasks([clip], None, [0, 1], ["triangulate", "egograph-batch"], sweep_clips=1)
    main = [t for t in tasks if t.sweep is None]
    assert len(main) == 4
    sweeps = [t for t in tasks if t.sweep is not None]
    assert len(sweeps) == sum(len(v) for v in bench.SWEEPS.values()) * len(bench.SWEEP_METHODS)
    assert {t.seed for t in sweeps} == {0}


def test_unknown_methods_are_refused(clip):
    assert [t.method for t in bench.bench_tasks([clip], None, [0], ["egograph-physics"])] == ["egograph-physics"]
    with pytest.raises(bench.BenchError, match="unknown method"):
        bench.bench_tasks([clip], None, [0], ["magic"])
    with pytest.raises(bench.BenchError, match="no motion clips"):
        bench.bench_tasks([], None, [0], ["triangulate"])


def test_sweeps_change_exactly_one_profile_parameter():
    p = load_profile(None)
    q = bench.swept_profile(p, ("outlier_rate", 0.2))
    assert q.detections.outlier_rate == 0.2 and q.detections.pixel_sigma == p.detections.pixel_sigma
    q = bench.swept_profile(p, ("mounting_offset_deg", 30.0))
    assert q.imus.mounting_offset_deg == (30.0, 30.0) and q.detections == p.detections
    with pytest.raises(bench.BenchError):
        bench.swept_profile(p, ("gravity", 1.0))


def test_a_task_row_has_every_protocol_metric_and_its_speed(clip):
    row = bench.run_task(bench.BenchTask(clip, None, None, 0, "triangulate"))
    assert "error" not in row, row.get("error")
    assert row["method"] == "triangulate" and row["motion"] == "walk" and row["clip"] == clip.stem
    for key in ["mpjpe_cm", "mpjpe_visible_cm", "orientation_deg", "jitter_mm", "jitter_truth_mm", "ngp_0mm_pct",
                "foot_skate_mm_per_frame", "frames_per_s", "peak_rss_mb", "seconds"]:
        assert key in row, key
    assert 0 < row["mpjpe_cm"] < 30 and row["frames_per_s"] > 0
    json.dumps(row, allow_nan=True)


def test_depth_withheld_reaches_every_method_and_is_summarised_apart(clip, monkeypatch):
    seen = []
    real_run_method = bench.run_method

    def spy(method, rec):
        seen.append(all(np.isnan(k.depth).all() for k in rec.keypoints.values()))
        return real_run_method(method, rec)

    monkeypatch.setattr(bench, "run_method", spy)
    task = bench.bench_tasks([clip], None, [0], ["triangulate"], depth=False)[0]
    row = bench.run_task(task)
    assert seen == [True] and row["depth"] is False and "error" not in row
    assert bench.run_task(bench.BenchTask(clip, None, None, 0, "triangulate"))["depth"] is True and seen == [True, False]
    assert "depth withheld" in bench.summary_markdown([row])
    with pytest.raises(bench.BenchError, match="mix runs with and without"):
        bench.summary_markdown([row, {**row, "depth": True}])


def test_the_streamed_rows_of_a_recording_come_from_one_stream(clip):
    """The streamed methods of a recording: one job, one stream (the same
    latency figures and seconds; two streams would differ in wall time), rows
    back in task order beside an ordinary task; the causal physics stage
    follows that stream, its step times beside the stream's latency and its
    wall time left out of the stream's own seconds."""
    methods = ("egograph-fixedlag", "triangulate", "egograph-fixedlag-smoothed", "egograph-fixedlag-physics")
    tasks = [bench.BenchTask(clip, None, None, 0, m) for m in methods]
    rows = bench.run_bench(tasks, jobs=2, progress=False)
    assert [r["method"] for r in rows] == [t.method for t in tasks]
    causal, smoothed, physics = rows[0], rows[2], rows[3]
    assert "error" not in causal and "error" not in smoothed and "error" not in physics
    for key in ("latency_median_ms", "latency_p99_ms", "latency_max_ms", "seconds"):
        assert causal[key] is not None and causal[key] == smoothed[key], key
    assert physics["latency_median_ms"] == causal["latency_median_ms"] and physics["seconds"] > causal["seconds"]
    assert physics["physics_step_median_ms"] > 0 and physics["root_residual_rms_pct_bw"] >= 0
    assert "physics_step_median_ms" not in causal
    assert "quiet_standing_force_bw" in physics and "quiet_standing_force_bw" not in causal  # the metric of estimates with dynamics
    assert "### Physics (methods with dynamics; means)" in bench.summary_markdown(rows)
    assert causal["mpjpe_cm"] != smoothed["mpjpe_cm"]  # the two outputs of the stream
    assert rows[1]["latency_median_ms"] is None
    with pytest.raises(bench.BenchError, match="one recording"):
        bench.run_tasks([tasks[0], bench.BenchTask(clip, None, None, 1, "egograph-fixedlag")])


def test_summary_and_readme_section(tmp_path):
    rows = [
        {"method": m, "clip": c, "motion": c.split("_")[1], "seed": s, "sweep": None, "sweep_value": None,
         "mpjpe_cm": v + s, "jitter_mm": 1.0}
        for m, v in [("filtered", 5.0), ("egograph-batch", 3.0)] for c in ["d_walk_1", "d_run_1"] for s in (0, 1)
    ]
    rows.append({"method": "egograph-batch", "clip": "d_walk_1", "motion": "walk", "seed": 0, "sweep": "pixel_sigma",
                 "sweep_value": 8.0, "mpjpe_cm": 4.0})
    rows.append({"method": "filtered", "clip": "d_run_1", "motion": "run", "seed": 2, "error": "ValueError: boom"})
    md = bench.summary_markdown(rows)
    assert "| egograph-batch | 4 | 3.50 |" in md and "| filtered | 4 | 5.50 |" in md
    assert md.index("| filtered |") < md.index("| egograph-batch |")  # protocol order
    assert "Robustness sweeps" in md and "Failed runs" in md and "boom" in md
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\n{bench.README_BEGIN}\nold\n{bench.README_END}\n\nafter\n")
    bench.update_readme(readme, rows, "results.json")
    text = readme.read_text()
    assert "old" not in text and "| egograph-batch | 4 | 3.50 |" in text and text.endswith("after\n")
    readme.write_text("no markers")
    with pytest.raises(bench.BenchError, match="markers"):
        bench.update_readme(readme, rows, "results.json")
    assert np.isfinite(rows[0]["mpjpe_cm"])


_ROW = {"method": "filtered", "clip": "d_walk_1", "motion": "walk", "seed": 0, "mpjpe_cm": 5.0}


@pytest.mark.parametrize(
    "rows, message",
    [
        ({"method": "filtered"}, r"expected a list of bench rows, got a JSON object"),
        ([], r"no bench rows \(an empty list\)"),
        ([{"name": "x", "value": 1.0}], r"row 0 is not a bench row: no 'method', 'clip', 'motion', 'seed'"),
        ([_ROW, {"clip": "d_walk_1", "motion": "walk", "seed": 0, "mpjpe_cm": 1.0}], r"row 1 .*: no 'method'"),
        ([_ROW, dict(_ROW, method="magic")], r"row 1 is not a bench row: unknown method 'magic'"),
        ([_ROW, [1, 2]], r"row 1 is not a bench row: expected an object, got a list"),
        ([{"method": "triangulate", "dataset": "gaittoolbox-s02-walk"}], r"row 0 .*: unknown method 'triangulate'"),
    ],
)
def test_rows_that_are_not_bench_rows_are_refused(tmp_path, rows, message):
    """Instead of a table of n/a that looks like a result."""
    with pytest.raises(bench.BenchError, match=message):
        bench.summary_markdown(rows)
    readme = tmp_path / "README.md"
    text = f"# x\n\n{bench.README_BEGIN}\nold\n{bench.README_END}\n"
    readme.write_text(text)
    with pytest.raises(bench.BenchError, match=message):
        bench.update_readme(readme, rows, "results.json")
    assert readme.read_text() == text


def test_bench_rows_pass_the_check():
    bench.check_rows([_ROW, {"method": "triangulate", "clip": "c", "motion": "run", "seed": 1, "error": "x"},
                      {"method": "imu-direct", "dataset": "gaittoolbox-s02-walk", "trial": "t"}])


def test_the_split_covers_every_shared_clip_once_a_third_for_tuning():
    from pathlib import Path

    from egograph.eval import split

    assert not set(split.TUNING_CLIPS) & set(split.TEST_CLIPS)
    shared = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "mocap" / "bandai-namco"
    if shared.is_dir():
        assert {p.stem for p in bench.clips_in(shared)} == set(split.TUNING_CLIPS) | set(split.TEST_CLIPS)
    assert len(split.TUNING_CLIPS) * 3 == len(split.TUNING_CLIPS) + len(split.TEST_CLIPS)
    kinds = " ".join(split.TUNING_CLIPS)
    assert all(k in kinds for k in ("walk", "hand", "kick", "run"))  # walking, arm, whole-body motions
    names = ["dataset-1_walk_normal_001", "dataset-1_bow_normal_001", "dataset-9_walk_normal_001"]
    assert split.select(names, "tuning") == names[:1] and split.select(names, "test") == names[1:2]
    assert split.select(names, "all") == names and split.split_of(names[2]) is None
    with pytest.raises(ValueError, match="unknown split"):
        split.select(names, "train")


def test_the_summary_has_the_test_and_tuning_means_of_shared_clips():
    rows = [{"method": "egograph-batch", "clip": c, "motion": "m", "seed": 0, "sweep": None, "mpjpe_cm": v}
            for c, v in [("dataset-1_walk_normal_001", 2.0), ("dataset-1_bow_normal_001", 4.0),
                         ("dataset-2_walk_normal_001", 6.0), ("dataset-9_walk_normal_001", 100.0)]]
    md = bench.summary_markdown(rows)
    assert "| test | egograph-batch | 2 | 5.00 |" in md and "| tuning | egograph-batch | 1 | 2.00 |" in md
    assert md.index("| test |") < md.index("| tuning |")
    assert "split" not in bench.summary_markdown(rows[-1:])
