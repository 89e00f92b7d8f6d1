"""What the recorder, the replayer and the report share: topic -> schema, and reading a file safely.

A recording is a standard MCAP file: one channel per concrete key (the topic is the Zenoh key),
message encoding ``protobuf``, schema = the ``FileDescriptorSet`` of the message's ``.proto`` file
and its dependencies, named with the message's full name (``a3cqp.v1.JointState``), as Foxglove and
``mcap-protobuf-support`` expect.

:func:`iter_records` reads a file in *file order* (the order the recorder received the samples),
validating chunk CRCs.  A file cut short (a recorder killed by SIGKILL, a full disk) yields every
message up to the last complete chunk and then reports the truncation; a file that is not MCAP, or
whose content is damaged, raises :class:`RecordingError` with a one-line reason.  The gap records
(:mod:`services.recorder.gaps`) met on the way are collected in :attr:`ReadResult.gaps`.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field

from services.common.keys import ROOT, Keys
from services.recorder.gaps import GAP_RECORD, Gap

MESSAGE_ENCODING = "protobuf"
SCHEMA_ENCODING = "protobuf"


class RecordingError(Exception):
    """A recording cannot be read: the message says why, in one line, with the file name."""


def message_class(key: str) -> type | None:
    """The protobuf class of a concrete key, also under a replay prefix (``replay/a3cqp/panda/...``)."""
    parts = key.split("/")
    for i in range(len(parts) - 2):
        if parts[i] != ROOT:
            continue
        try:
            cls = Keys(parts[i + 1]).message_for("/".join(parts[i:]))
        except ValueError:
            continue
        if cls is not None:
            return cls
    return None


def schema_data(cls: type) -> bytes:
    """The serialized FileDescriptorSet of ``cls``'s file and all its dependencies."""
    from mcap_protobuf.schema import build_file_descriptor_set

    return build_file_descriptor_set(cls).SerializeToString()


@dataclass
class RawMessage:
    topic: str
    schema_name: str
    log_time: int
    publish_time: int
    sequence: int
    data: bytes


@dataclass
class ReadResult:
    """Filled in by :func:`iter_records` as it goes: how the file ended."""

    messages: int = 0
    truncated: bool = False
    reason: str = ""
    summary: bool = False      # the file was closed cleanly (footer and summary present)
    gaps: list[Gap] = field(default_factory=list)  # the samples the recorder knew it missed


def _describe(exc: BaseException) -> str:
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def iter_records(path: str | os.PathLike, result: ReadResult | None = None) -> Iterator[RawMessage]:
    """Every message of ``path`` in file order; see the module docstring for damaged files."""
    from mcap.exceptions import EndOfFile, InvalidMagic, McapError
    from mcap.records import Channel, Footer, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    result = result if result is not None else ReadResult()
    path = os.fspath(path)
    try:
        size = os.path.getsize(path)
        stream = open(path, "rb")  # noqa: SIM115 - closed in the finally below
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open: {exc.strerror or exc}") from None
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    try:
        reader = StreamReader(stream, validate_crcs=True, record_size_limit=max(size, 1 << 16))
        records = reader.records
        while True:
            try:
                record = next(records)
            except StopIteration:
                break
            except InvalidMagic:
                if result.messages:
                    raise RecordingError(f"{path}: damaged end of file after {result.messages} "
                                         "messages (bad closing magic)") from None
                raise RecordingError(f"{path}: not an MCAP file (bad magic bytes)") from None
            except (EndOfFile, struct.error, zlib.error, EOFError) as exc:
                if stream.tell() >= size:  # ran into the end of the file: it was cut short
                    result.truncated = True
                    result.reason = (f"{path}: file ends abruptly after {result.messages} messages "
                                     "(not closed cleanly: read up to the last complete chunk)")
                    break
                raise RecordingError(f"{path}: corrupt at byte {stream.tell()}: {_describe(exc)}") from None
            except (McapError, ValueError, UnicodeDecodeError, KeyError) as exc:
                # CRC mismatch, impossible record length, undecodable chunk: damaged content
                if stream.tell() >= size and result.messages:
                    result.truncated = True
                    result.reason = (f"{path}: last record incomplete after {result.messages} "
                                     f"messages ({_describe(exc)}); read up to the last complete chunk")
                    break
                raise RecordingError(f"{path}: corrupt at byte {stream.tell()}: {_describe(exc)}") from None
            except Exception as exc:  # noqa: BLE001 - zstd errors and anything the parser raises
                raise RecordingError(f"{path}: corrupt at byte {stream.tell()}: {_describe(exc)}") from None
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Footer):
                result.summary = True
            elif isinstance(record, Metadata) and record.name == GAP_RECORD:
                result.gaps.append(Gap.from_metadata(record.metadata))
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None:
                    raise RecordingError(f"{path}: message on unknown channel {record.channel_id}")
                schema = schemas.get(channel.schema_id)
                result.messages += 1
                yield RawMessage(channel.topic, schema.name if schema else "", record.log_time,
                                 record.publish_time, record.sequence, record.data)
    finally:
        stream.close()
    if result.messages == 0 and result.truncated:
        raise RecordingError(result.reason.replace("after 0 messages ", "before any message "))


def read_all(path: str | os.PathLike, warn=None) -> list[RawMessage]:
    """All messages of a recording; a truncation is passed to ``warn(text)`` (default: stderr)."""
    import sys

    result = ReadResult()
    messages = list(iter_records(path, result))
    if result.truncated:
        (warn or (lambda text: print(f"warning: {text}", file=sys.stderr, flush=True)))(result.reason)
    return messages
