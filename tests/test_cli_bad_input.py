"""The command line never destroys a file: outputs that are not files, outputs
that are the input, unwritable folders found before the work, interrupted writes."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import stat
from pathlib import Path

import pytest

from mcap_edit import break_one_message

from egograph import cli
from egograph.cli import main
from egograph.io import mcap
from egograph.io.mcap import read_recording, write_recording
from egograph.recording import ForeignChannel


@pytest.fixture(scope="module")
def recording_file(tmp_path_factory) -> Path:
    """A short simulated recording with a channel and a metadata record of another tool's."""
    path = tmp_path_factory.mktemp("rec") / "rec.mcap"
    assert main(["simulate", "procedural:8", "--seed", "1", "--out", str(path)]) == 0
    rec = read_recording(path)
    t0 = int(rec.headset.stamps_ns[0])
    notes = ForeignChannel("/user/notes", "json", "user.Note", "jsonschema", b"{}", {"by": "tester"},
                           (t0,), (t0,), (0,), (b'{"note": "keep me"}',))
    write_recording(path, dataclasses.replace(rec, foreign_channels=(notes,), foreign_metadata={"user": {"a": "b"}}))
    return path


@pytest.fixture
def rec_copy(recording_file: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "rec.mcap"
    copy.write_bytes(recording_file.read_bytes())
    return copy


def smooth(rec: Path, out: Path | str, *extra: str) -> int:
    return main(["smooth", str(rec), "--out", str(out), "--iterations", "1", "--no-progress", *extra])


def no_solve(monkeypatch) -> None:
    """Any solve fails the test: the checks must come first."""
    import egograph.solvers.batch as batch

    monkeypatch.setattr(batch, "smooth", lambda *a, **k: pytest.fail("the solve ran before the output was checked"))


def test_the_null_device_is_written_through(rec_copy: Path) -> None:
    assert smooth(rec_copy, os.devnull) == 0
    assert stat.S_ISCHR(os.stat(os.devnull).st_mode)


def test_an_output_that_is_not_a_file_is_refused(rec_copy: Path, tmp_path: Path, monkeypatch, capsys) -> None:
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    no_solve(monkeypatch)
    assert smooth(rec_copy, fifo) == 2
    assert "--out" in capsys.readouterr().err and stat.S_ISFIFO(os.stat(fifo).st_mode)
    assert smooth(rec_copy, tmp_path) == 2  # a folder
    assert "is a directory" in capsys.readouterr().err


@pytest.mark.parametrize("how", ["same_name", "symlink", "hard_link", "dot_path"])
def test_the_input_is_not_overwritten(rec_copy: Path, tmp_path: Path, how: str, monkeypatch, capsys) -> None:
    out = {"same_name": rec_copy, "symlink": tmp_path / "link.mcap", "hard_link": tmp_path / "hard.mcap",
           "dot_path": tmp_path / "." / "rec.mcap"}[how]
    if how == "symlink":
        out.symlink_to(rec_copy)
    if how == "hard_link":
        os.link(rec_copy, out)
    before = rec_copy.read_bytes()
    no_solve(monkeypatch)
    assert smooth(rec_copy, out) == 2
    err = capsys.readouterr().err
    assert "is the input file" in err and "--force" in err
    assert rec_copy.read_bytes() == before


def test_stream_does_not_overwrite_its_input_either(rec_copy: Path, tmp_path: Path, capsys) -> None:
    link = tmp_path / "link.mcap"
    os.link(rec_copy, link)
    before = rec_copy.read_bytes()
    assert main(["stream", str(rec_copy), "--out", str(link), "--no-progress"]) == 2
    assert "is the input file" in capsys.readouterr().err and rec_copy.read_bytes() == before


def test_force_rewrites_the_input_and_keeps_what_egograph_does_not_read(rec_copy: Path, tmp_path: Path) -> None:
    before = read_recording(rec_copy)
    assert smooth(rec_copy, rec_copy, "--force") == 0
    after = read_recording(rec_copy)
    assert after.estimate is not None and after.truth is not None
    assert after.foreign_channels == before.foreign_channels and after.foreign_metadata == {"user": {"a": "b"}}
    assert [p.name for p in tmp_path.iterdir()] == ["rec.mcap"]


def test_outputs_must_differ_from_each_other(rec_copy: Path, tmp_path: Path, monkeypatch, capsys) -> None:
    no_solve(monkeypatch)
    out = tmp_path / "est.mcap"
    assert smooth(rec_copy, out, "--bvh", str(out)) == 2
    assert "--bvh and --out are the same file" in capsys.readouterr().err


@pytest.mark.parametrize("where", ["under_a_file", "read_only_mount"])
def test_an_unwritable_output_is_found_before_the_solve(rec_copy: Path, tmp_path: Path, where: str, monkeypatch, capsys) -> None:
    if where == "under_a_file":
        out = rec_copy / "est.mcap"
    else:
        out = Path("/proc/egograph-test/est.mcap")
    no_solve(monkeypatch)
    assert smooth(rec_copy, out) == 2
    err = capsys.readouterr().err
    assert f"--out {out}" in err and ".tmp" not in err


def test_sigterm_during_a_write_leaves_no_temporary(rec_copy: Path, tmp_path: Path, monkeypatch, capsys) -> None:
    out = tmp_path / "est.mcap"
    out.write_bytes(b"the previous estimate")
    write = mcap._write_mcap

    def killed_halfway(f, streams, rec):
        f.write(b"x" * 1000)
        os.kill(os.getpid(), signal.SIGTERM)
        write(f, streams, rec)
        pytest.fail("SIGTERM did not stop the write")

    monkeypatch.setattr(mcap, "_write_mcap", killed_halfway)
    assert smooth(rec_copy, out) == cli.EXIT_TERMINATED
    err = capsys.readouterr().err
    assert "terminated" in err and "Traceback" not in err
    assert out.read_bytes() == b"the previous estimate"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["est.mcap", "rec.mcap"]
    assert signal.getsignal(signal.SIGTERM) is not cli._raise_terminated  # main restores the handler


def test_ctrl_c_prints_no_traceback(rec_copy: Path, tmp_path: Path, monkeypatch, capsys) -> None:
    import egograph.solvers.batch as batch

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(batch, "smooth", interrupted)
    assert smooth(rec_copy, tmp_path / "est.mcap") == cli.EXIT_INTERRUPTED
    err = capsys.readouterr().err
    assert "interrupted" in err and "Traceback" not in err
    assert not (tmp_path / "est.mcap").exists()


def test_a_damaged_truth_does_not_stop_a_solve(rec_copy: Path, tmp_path: Path, capsys) -> None:
    bad = break_one_message(rec_copy, tmp_path / "bad.mcap", "/truth/keypoints", 3, lambda m: m["positions"].pop())
    out = tmp_path / "est.mcap"
    assert smooth(bad, out) == 0
    assert "accuracy" not in capsys.readouterr().out
    back, report = mcap.read_recording_and_report(out, truth_errors="warn")
    assert back.estimate is not None and back.truth is None and "/truth/keypoints message 3" in report.truth_error


def test_stream_drops_bad_messages_by_default_and_counts_them(rec_copy: Path, tmp_path: Path, capsys) -> None:
    bad = break_one_message(rec_copy, tmp_path / "bad.mcap", "/imu/l_wrist", 10, lambda m: m["orientation"].update(w=None))
    bad = break_one_message(bad, tmp_path / "bad2.mcap", "/camera/left/keypoints", 20, lambda m: m.update(timestamp={"sec": 0, "nsec": 5}))
    stats = tmp_path / "stats.json"
    argv = ["stream", str(bad), "--out", str(tmp_path / "est.mcap"), "--stats", str(stats), "--no-progress"]
    assert main([*argv, "--strict"]) == 2
    assert "error: /camera/left/keypoints message 20" in capsys.readouterr().err
    assert main(argv) == 0
    assert "2 unreadable" in capsys.readouterr().out
    unreadable = json.loads(stats.read_text())["unreadable_messages"]
    assert unreadable == {"/imu/l_wrist": {"not finite": 1}, "/camera/left/keypoints": {"out of order": 1}}


def test_a_recording_without_headset_is_refused_by_smooth_and_stream(rec_copy: Path, tmp_path: Path, capsys) -> None:
    rec = read_recording(rec_copy)
    headless = tmp_path / "headless.mcap"
    write_recording(headless, dataclasses.replace(rec, headset=None))
    for command in ("smooth", "stream"):
        assert main([command, str(headless), "--out", str(tmp_path / "est.mcap"), "--no-progress"]) == 2
        err = capsys.readouterr().err
        assert "no headset poses" in err and "undetermined" in err, command
    assert not (tmp_path / "est.mcap").exists()


def test_an_imu_only_recording_is_refused_by_stream(rec_copy: Path, tmp_path: Path, capsys) -> None:
    from egograph.recording import ImuPlacement

    rec = read_recording(rec_copy)
    imu = rec.imus["l_wrist"]
    rig = dataclasses.replace(rec.rig, imus=(ImuPlacement("pelvis_imu", "pelvis", 0.5),))
    imu_only = dataclasses.replace(rec, rig=rig, headset=None, keypoints={}, truth=None,
                                   imus={"pelvis_imu": dataclasses.replace(imu, name="pelvis_imu")})
    path = tmp_path / "imu.mcap"
    write_recording(path, imu_only)
    assert main(["stream", str(path), "--out", str(tmp_path / "est.mcap"), "--no-progress"]) == 2
    assert "IMU only" in capsys.readouterr().err


def test_simulate_refuses_a_motion_that_cannot_fit_in_memory(tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.setattr(cli, "_available_memory_bytes", lambda: 100e6)
    assert main(["simulate", "procedural:8", "--out", str(tmp_path / "rec.mcap")]) == 2
    assert "would need about 0.2 GB of memory, 0.1 GB are available" in capsys.readouterr().err
    assert not (tmp_path / "rec.mcap").exists()
