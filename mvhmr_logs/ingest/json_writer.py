"""Write multi-camera recordings as Foxglove **JSON** MCAP (``json`` messages, ``jsonschema`` schemas).

The same topics and methods as ``FoxgloveMcapWriter`` (writer.py); each protobuf message it would
write is written as its JSON form instead, the way Foxglove's own JSON schemas spell them: field
names as in the schema, times as ``{"sec", "nsec"}``, bytes as base64. For tests and sample
files (the corpus's Foxglove JSON recordings).
"""

from __future__ import annotations

import base64
import json
from collections.abc import Mapping
from typing import Any

from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.message import Message
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.writer import CompressionType, Writer

from mvhmr_logs.ingest.writer import FoxgloveMcapWriter


def message_to_json(message: Message) -> dict[str, Any]:
    """A protobuf message as Foxglove's JSON encoding of it."""
    out: dict[str, Any] = {}
    for fd, value in message.ListFields():
        if fd.is_repeated:
            out[fd.name] = [_value(fd, v) for v in value]
        else:
            out[fd.name] = _value(fd, value)
    return out


def _value(fd: FieldDescriptor, value: Any) -> Any:
    if isinstance(value, Timestamp):
        return {"sec": int(value.seconds), "nsec": int(value.nanos)}
    if isinstance(value, Message):
        return message_to_json(value)
    if fd.type == FieldDescriptor.TYPE_BYTES:
        return base64.b64encode(bytes(value)).decode("ascii")
    return value


class FoxgloveJsonMcapWriter(FoxgloveMcapWriter):
    """``FoxgloveMcapWriter`` with JSON message encoding (see the module docstring)."""

    def _open_writer(self, chunk_size: int, compression: CompressionType) -> Writer:
        writer = Writer(self._file, chunk_size=chunk_size, compression=compression)
        writer.start(profile="", library="mvhmr-logs json writer")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        return writer

    def write_message(self, topic: str, message: Any, t_ns: int, log_time_ns: int | None = None) -> None:
        name = message.DESCRIPTOR.full_name
        if name not in self._schemas:
            schema = json.dumps({"title": name, "type": "object"}).encode()
            self._schemas[name] = self._writer.register_schema(name, "jsonschema", schema)
        if topic not in self._channels:
            self._channels[topic] = self._writer.register_channel(topic, "json", self._schemas[name])
        log = int(t_ns if log_time_ns is None else log_time_ns)
        data = json.dumps(message_to_json(message)).encode()
        self._writer.add_message(self._channels[topic], log_time=log, data=data, publish_time=log)

    def write_metadata(self, name: str, data: Mapping[str, str]) -> None:
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})
