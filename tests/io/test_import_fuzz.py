"""Fuzzing ``egograph import``: seeded mutations of the example rig's files
(truncation, lost, repeated or swapped lines, numbers made NaN, huge,
negative or garbage) must import to a recording that writes (the MCAP
writer validates it as a reader would) or fail with an
:class:`ImportFileError` naming a file; nothing else may escape."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from egograph.io.importers import ImportFileError
from egograph.io.importers.rig_file import import_recording
from egograph.io.mcap import write_recording

EXAMPLE = Path(__file__).parent / "data" / "import_example"
FILES = ("rig.yaml", "camchain.yaml", "left_coco.json", "right_stamps.txt", "trajectory.tum",
         "l_wrist.csv", "r_wrist.csv", "l_ankle.csv", "r_ankle.csv")
CASES = 60
_NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e[+-]?\d+)?")


def _mutate(text: str, rng: np.random.Generator) -> str:
    lines = text.splitlines()
    kind = rng.integers(7)
    if kind == 0:  # truncated file
        return text[: int(rng.integers(len(text)))]
    k = int(rng.integers(len(lines)))
    if kind == 1:
        del lines[k]
    elif kind == 2:
        lines.insert(k, lines[k])
    elif kind == 3:
        j = int(rng.integers(len(lines)))
        lines[k], lines[j] = lines[j], lines[k]
    elif kind == 4:
        lines.insert(k, "garbage, 1, 2, {, ]")
    else:  # one number replaced
        matches = list(_NUMBER.finditer(text))
        if not matches:
            return text + "\n!!"
        m = matches[int(rng.integers(len(matches)))]
        value = ["nan", "1e400", "-7", "abc", "", "0", "1e30"][int(rng.integers(7))]
        return text[: m.start()] + value + text[m.end():]
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("case", range(CASES))
def test_a_damaged_example_imports_or_is_refused_naming_a_file(tmp_path, case):
    rng = np.random.default_rng(1000 + case)
    folder = tmp_path / "rig"
    shutil.copytree(EXAMPLE, folder)
    name = FILES[case % len(FILES)]
    path = folder / name
    path.write_text(_mutate(path.read_text(), rng))
    try:
        rec = import_recording(folder / "rig.yaml")
    except ImportFileError as exc:
        assert str(folder) in str(exc) or "rig" in str(exc), exc
        return
    write_recording(tmp_path / "out.mcap", rec)  # a recording the reader would accept
