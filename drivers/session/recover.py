"""Salvage a session cut short (crash, power loss, full disk): copy every complete record to a new file.

The MCAP stream is read front to back without its summary; schemas, channels, messages of every
complete chunk, metadata and attachments are re-written into a fresh, indexed file. Reading stops
at the first incomplete or corrupt record: what follows it (at most the chunk being written when
the recording stopped) is lost, and the report says how many bytes that was.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from drivers.errors import SessionError

__all__ = ["RecoveryReport", "recover_session"]


class _CountingFile:
    """A read-only file wrapper that remembers how far the reader got."""

    def __init__(self, f) -> None:
        self._f = f
        self.offset = 0

    def read(self, n: int = -1) -> bytes:
        data = self._f.read(n)
        self.offset += len(data)
        return data


@dataclass
class RecoveryReport:
    messages: dict[str, int] = field(default_factory=dict)
    metadata: int = 0
    attachments: int = 0
    bytes_total: int = 0
    bytes_salvaged: int = 0
    stopped_by: str = ""

    @property
    def bytes_lost(self) -> int:
        return self.bytes_total - self.bytes_salvaged

    def summary(self) -> str:
        counts = ", ".join(f"{topic} {n}" for topic, n in sorted(self.messages.items())) or "no messages"
        tail = f"; lost the last {self.bytes_lost} bytes ({self.stopped_by})" if self.bytes_lost else "; nothing lost"
        return f"recovered {sum(self.messages.values())} messages ({counts}), {self.metadata} metadata records{tail}"


def recover_session(src: str | os.PathLike, dst: str | os.PathLike, *, compression: str = "zstd") -> RecoveryReport:
    """Copy every complete record of `src` into a new indexed session `dst`."""
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise SessionError(f"{dst}: the output must be a new file, not the damaged one")
    report = RecoveryReport(bytes_total=src.stat().st_size)
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    channel_topics: dict[int, str] = {}
    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
    try:
        source = open(src, "rb")  # noqa: SIM115 - closed below
    except OSError as error:
        raise SessionError(f"{src}: cannot open: {error.strerror}") from None
    with source, open(dst, "wb") as out:
        counting = _CountingFile(source)
        writer = Writer(out, compression=comp)
        profile = "ros2"
        started = False
        last_good = 0
        try:
            for record in StreamReader(counting, skip_magic=False).records:
                if not started:
                    profile = getattr(record, "profile", profile)
                    writer.start(profile=profile, library="hybrid-rig recover")
                    started = True
                if isinstance(record, Schema):
                    schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
                elif isinstance(record, Channel):
                    channel_ids[record.id] = writer.register_channel(
                        record.topic, record.message_encoding, schema_ids.get(record.schema_id, 0), record.metadata)
                    channel_topics[record.id] = record.topic
                elif isinstance(record, Message) and record.channel_id in channel_ids:
                    writer.add_message(channel_ids[record.channel_id], record.log_time, record.data,
                                       record.publish_time, record.sequence)
                    topic = channel_topics[record.channel_id]
                    report.messages[topic] = report.messages.get(topic, 0) + 1
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, record.metadata)
                    report.metadata += 1
                elif isinstance(record, Attachment):
                    writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type,
                                          record.data)
                    report.attachments += 1
                last_good = counting.offset
            report.stopped_by = "end of file"
        except (McapError, EOFError, ValueError) as error:
            report.stopped_by = f"{type(error).__name__} after byte {last_good}"
        if not started:
            out.close()
            dst.unlink(missing_ok=True)
            raise SessionError(f"{src}: not an MCAP session (no readable header)")
        writer.finish()
        report.bytes_salvaged = last_good if report.stopped_by != "end of file" else report.bytes_total
    return report
