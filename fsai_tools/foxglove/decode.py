"""Reading an MCAP back with the schemas it carries: protobuf messages are decoded with the
file descriptor set embedded in their schema record, JSON messages are checked against their
JSON schema. Used by the tests and the benchmark; any MCAP reader does the same."""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass
class Record:
    """One message read back: its topic, schema name, log time and decoded payload."""

    topic: str
    schema: str
    log_time: int
    message: Any          # a protobuf message, or a dict for JSON channels


def _protobuf_class(name: str, data: bytes) -> Any:
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(data)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def read_records(path: Path | str) -> Iterator[Record]:
    """Every message of an MCAP file, decoded with its own schema (in file order)."""
    import jsonschema
    from mcap.reader import make_reader

    classes: dict[int, Any] = {}
    validators: dict[int, Any] = {}
    with open(path, 'rb') as fh:
        for schema, channel, msg in make_reader(fh).iter_messages():
            if schema is None:
                raise ValueError(f'{path}: channel {channel.topic} has no schema')
            if channel.message_encoding == 'protobuf':
                if schema.id not in classes:
                    classes[schema.id] = _protobuf_class(schema.name, schema.data)
                decoded: Any = classes[schema.id].FromString(msg.data)
            elif channel.message_encoding == 'json':
                if schema.id not in validators:
                    validators[schema.id] = jsonschema.Draft202012Validator(
                        json.loads(schema.data))
                decoded = json.loads(msg.data)
                validators[schema.id].validate(decoded)
            else:
                raise ValueError(f'{path}: channel {channel.topic} has encoding '
                                 f'{channel.message_encoding!r}')
            yield Record(channel.topic, schema.name, msg.log_time, decoded)


def topics(path: Path | str) -> dict[str, str]:
    """Topic -> schema name of every channel in the file's summary."""
    from mcap.reader import make_reader

    with open(path, 'rb') as fh:
        summary = make_reader(fh).get_summary()
    if summary is None:
        return {}
    return {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
