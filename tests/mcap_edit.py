"""Editing a valid MCAP recording into an invalid one, message by message (tests only)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap.writer import Writer

Edit = Callable[[str, int, dict[str, Any]], Any]


def rewrite(
    src: Path,
    dst: Path,
    edit: Edit = lambda topic, i, msg: msg,
    *,
    drop: tuple[str, ...] = (),
    rename: dict[str, str] | None = None,
    edit_schema: Callable[[dict[str, Any]], dict[str, Any]] = lambda s: s,
) -> Path:
    """Copy an MCAP file message by message; ``edit`` returns a message, raw bytes, or None to drop it."""
    with open(src, "rb") as f:
        reader = make_reader(f)
        metadata = list(reader.iter_metadata())
        records = list(reader.iter_messages(log_time_order=False))
    rename = rename or {}
    with open(dst, "wb") as out:
        writer = Writer(out)
        writer.start()
        channels: dict[int, int] = {}
        counts: dict[str, int] = {}
        for schema, channel, message in records:
            if channel.topic in drop:
                continue
            if channel.id not in channels:
                schema_id = 0
                if schema is not None:
                    data = json.dumps(edit_schema(json.loads(schema.data))).encode() if schema.encoding == "jsonschema" else schema.data
                    schema_id = writer.register_schema(schema.name, schema.encoding, data)
                topic = rename.get(channel.topic, channel.topic)
                channels[channel.id] = writer.register_channel(topic, channel.message_encoding, schema_id, channel.metadata)
            i = counts[channel.topic] = counts.get(channel.topic, -1) + 1
            if channel.message_encoding == "json":
                msg = edit(channel.topic, i, json.loads(message.data))
            else:
                msg = message.data
            if msg is None:
                continue
            data = msg if isinstance(msg, bytes) else json.dumps(msg).encode()
            writer.add_message(channels[channel.id], message.log_time, data, message.publish_time, message.sequence)
        for m in metadata:
            writer.add_metadata(m.name, m.metadata)
        writer.finish()
    return dst


def edit_at(topic: str, index: int, change: Callable[[dict[str, Any]], Any]) -> Edit:
    """An edit that applies ``change`` in place to one message."""

    def edit(t: str, i: int, msg: dict[str, Any]) -> Any:
        if t == topic and i == index:
            change(msg)
        return msg

    return edit


def break_one_message(src: Path, dst: Path, topic: str, index: int, change: Callable[[dict[str, Any]], Any]) -> Path:
    """``src`` with ``change`` applied in place to message ``index`` of ``topic``, written to ``dst``."""
    return rewrite(src, dst, edit_at(topic, index, change))
