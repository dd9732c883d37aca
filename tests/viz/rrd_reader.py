"""Reading an .rrd back with rerun's own reader (``rerun.chunk.RrdReader``):
per entity, its static components and its rows on the ``frame`` timeline.

(rerun 0.41's dataframe query, ``ChunkStore.reader``, needs DataFusion,
which the project does not install; the chunks' Arrow record batches carry
the same data.)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import pyarrow as pa
import rerun as rr


@dataclass
class EntityData:
    """static: component -> value; rows: component -> {frame: value} (the
    last logged wins); time: frame -> the ``time`` timeline's value [ns]."""

    static: dict[str, object] = field(default_factory=dict)
    rows: dict[str, dict[int, object]] = field(default_factory=dict)
    time: dict[int, int] = field(default_factory=dict)

    def at(self, component: str, frame: int):
        return self.rows[component][frame]


def _values(column: pa.Array) -> list:
    if pa.types.is_duration(column.type):
        column = column.cast(pa.int64())
    return column.to_pylist()


def read_rrd(path) -> dict[str, EntityData]:
    """Every entity of the (first) recording in ``path``."""
    out: dict[str, EntityData] = {}
    for chunk in rr.chunk.RrdReader(path).stream():
        data = out.setdefault(chunk.entity_path, EntityData())
        batch = chunk.to_record_batch()
        components = [n for n in batch.schema.names if ":" in n]
        if chunk.is_static:
            for name in components:
                data.static[name.split(":", 1)[1]] = _values(batch.column(name))[-1]
            continue
        if "frame" not in batch.schema.names:
            continue
        frames = _values(batch.column("frame"))
        if "time" in batch.schema.names:
            data.time.update(zip(frames, _values(batch.column("time"))))
        for name in components:
            values = _values(batch.column(name))
            target = data.rows.setdefault(name.split(":", 1)[1], {})
            for f, v in zip(frames, values):
                if v is not None:
                    target[f] = v
    return out
