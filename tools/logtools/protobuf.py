"""Decode the protobuf channels of a log (Foxglove's well-known schemas) into plain dicts.

A channel's schema record holds a serialized FileDescriptorSet (as Foxglove's SDK writes it);
the `protobuf` package builds the message class from it once per schema.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache
from typing import Any

from tools.errors import LogFileError


@lru_cache(maxsize=64)
def decoder(schema_name: str, schema_data: bytes) -> Callable[[bytes], dict[str, Any]]:
    """A function from message bytes to a dict (field names as in the .proto)."""
    try:
        from google.protobuf import descriptor_pb2, descriptor_pool, json_format, message_factory
    except ImportError as e:  # pragma: no cover - a declared dependency
        raise LogFileError("reading protobuf channels needs the 'protobuf' package") from e
    fds = descriptor_pb2.FileDescriptorSet()
    try:
        fds.ParseFromString(schema_data)
        pool = descriptor_pool.DescriptorPool()
        for f in fds.file:
            pool.Add(f)
        cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))
    except Exception as e:  # protobuf raises several unrelated types for a bad descriptor
        raise LogFileError(f"protobuf schema {schema_name}: unusable: {e}") from e

    def decode(data: bytes) -> dict[str, Any]:
        msg = cls()
        msg.ParseFromString(data)
        return json_format.MessageToDict(msg, preserving_proto_field_name=True)

    return decode
