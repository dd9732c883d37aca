"""YAML configuration files read with located errors: sensor profiles
(:mod:`egograph.sim.profile`) and import rig files
(:mod:`egograph.io.importers.rig_file`).

Every error names the file and the key path (``imus.l_wrist.along``); a key
repeated in one mapping and a key the reader does not know are errors, the
latter with the closest known key as a hint, because a silently ignored key
is a setting the user believes in and the program does not apply.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Hashable, Mapping
from pathlib import Path
from typing import Any

import yaml

SUGGEST_CUTOFF = 0.8
"""difflib similarity above which an unknown key gets a "did you mean": one
or two wrong letters in a key of five or more score above it; looser matches
mostly name an unrelated key."""


class _DuplicateKey(yaml.YAMLError):
    """A key repeated in one YAML mapping (``line`` and ``first`` are 1-based)."""

    def __init__(self, key: Any, line: int, first: int):
        super().__init__(f"duplicate key {key!r}")
        self.key, self.line, self.first = key, line, first


class _UniqueKeyLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses a key repeated in one mapping: PyYAML
    keeps the last value silently, so a pasted-in second ``dropout_rate``
    would override the first unseen. Keys brought in by a ``<<`` merge may
    still be overridden, as YAML intends."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            first_line: dict[Any, int] = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=deep)
                if not isinstance(key, Hashable):
                    continue  # the base class reports unhashable keys
                line = key_node.start_mark.line + 1
                if key in first_line:
                    raise _DuplicateKey(key, line, first_line[key])
                first_line[key] = line
        return super().construct_mapping(node, deep=deep)


def load_yaml(file: Path, error: type[Exception]) -> Any:
    """The YAML tree of ``file``; ``error`` (naming the file, and the line of a
    repeated key) for invalid YAML or a key repeated in one mapping."""
    try:
        return yaml.load(file.read_text(encoding="utf-8"), Loader=_UniqueKeyLoader)
    except _DuplicateKey as exc:
        raise error(
            f"{file}: line {exc.line}: duplicate key {exc.key!r} (first on line {exc.first}); "
            "YAML would keep only the last"
        ) from None
    except yaml.YAMLError as exc:
        raise error(f"{file}: not valid YAML ({exc})") from None
    except UnicodeDecodeError as exc:
        raise error(f"{file}: not UTF-8 text ({exc})") from None


def closest_hint(key: Any, known: set[str]) -> str:
    """The hint ``" (did you mean 'x'?)"`` naming the known key closest to ``key``, or ""."""
    match = difflib.get_close_matches(str(key), sorted(known), n=1, cutoff=SUGGEST_CUTOFF)
    return f" (did you mean {match[0]!r}?)" if match else ""


class Reader:
    """Reads typed values from the YAML tree, naming the file and the key path.

    Args:
        source: the file's name, first in every message.
        error: the exception type raised (a ``ValueError`` subclass).
        refusal: the sentence :meth:`refuse_unknown` puts before the unknown keys.
    """

    def __init__(self, source: str, error: type[Exception], refusal: str = "unknown keys"):
        self.source = source
        self.error_type = error
        self.refusal = refusal
        self.unknown: list[str] = []

    def error(self, key: str, msg: str) -> Exception:
        return self.error_type(f"{self.source}: {key}: {msg}")

    def section(self, node: Any, key: str, parent: str = "") -> Mapping[str, Any]:
        path = f"{parent}.{key}" if parent else key
        if not isinstance(node, Mapping) or key not in node:
            raise self.error(path, "missing key")
        value = node[key]
        if not isinstance(value, Mapping):
            raise self.error(path, f"expected a mapping, got {type(value).__name__}")
        return value

    def value(self, node: Mapping[str, Any], key: str, parent: str, default: Any = ...) -> tuple[Any, str]:
        path = f"{parent}.{key}" if parent else key
        if key not in node:
            if default is ...:
                raise self.error(path, "missing key")
            return default, path
        return node[key], path

    def number(self, node, key, parent, *, lo=None, hi=None, positive=False, default=...) -> float:
        v, path = self.value(node, key, parent, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.error(path, f"expected a finite number, got {v!r}")
        v = float(v)
        if positive and not v > 0:
            raise self.error(path, f"must be positive, got {v}")
        if lo is not None and v < lo:
            raise self.error(path, f"must be >= {lo}, got {v}")
        if hi is not None and v > hi:
            raise self.error(path, f"must be <= {hi}, got {v}")
        return v

    def integer(self, node, key, parent, *, lo: int = 1) -> int:
        """A whole number >= ``lo``; an integer-valued float (640.0) is accepted
        as that integer, a fractional one (640.7) refused rather than truncated."""
        v, path = self.value(node, key, parent)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v == int(v)):
            raise self.error(path, f"expected a whole number, got {v!r}")
        if v < lo:
            raise self.error(path, f"must be >= {lo}, got {int(v)}")
        return int(v)

    def string(self, node, key, parent, *, choices: tuple[str, ...] | None = None, default=...) -> str:
        v, path = self.value(node, key, parent, default)
        if not isinstance(v, str) or not v:
            raise self.error(path, f"expected a non-empty string, got {v!r}")
        if choices is not None and v not in choices:
            raise self.error(path, f"must be one of {list(choices)}, got {v!r}{closest_hint(v, set(choices))}")
        return v

    def vector(self, node, key, parent, n: int, default=...) -> tuple[float, ...]:
        v, path = self.value(node, key, parent, default)
        if not isinstance(v, (list, tuple)) or len(v) != n:
            raise self.error(path, f"expected a list of {n} numbers, got {v!r}")
        sub = {str(i): x for i, x in enumerate(v)}
        return tuple(self.number(sub, str(i), path) for i in range(n))

    def interval(self, node, key, parent, *, lo=None, hi=None, default=...) -> tuple[float, float]:
        a, b = self.vector(node, key, parent, 2, default)
        path = f"{parent}.{key}"
        if a > b:
            raise self.error(path, f"range must be [low, high], got [{a}, {b}]")
        if (lo is not None and a < lo) or (hi is not None and b > hi):
            raise self.error(path, f"range [{a}, {b}] must lie within [{lo}, {hi}]")
        return a, b

    def note_unknown(self, node: Mapping[str, Any], known: set[str], parent: str) -> None:
        """Note every key of ``node`` not in ``known``, with the closest known
        key when one is close; :meth:`refuse_unknown` raises on them."""
        for key in sorted(set(node) - known, key=str):
            self.unknown.append(f"{parent + '.' if parent else ''}{key}{closest_hint(key, known)}")

    def refuse_unknown(self) -> None:
        """Every noted unknown key in one error, never ignored."""
        if self.unknown:
            raise self.error_type(f"{self.source}: {self.refusal}: {'; '.join(self.unknown)}")
