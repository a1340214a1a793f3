"""Read a session back: its summary, metadata, frames, event packets and (simulated) ground truth.

A file without a summary (a recording cut short) is refused with a message that names
`rig recover`, and one still being recorded says so; anything that is not an MCAP session says so in
one line. Damage is never read as data: the summary must match its CRC when the file is opened, and
each chunk is checked against it as it is read (`chunks.py`: the record the index names, its CRC, its
message counts, each topic's total); a failure names the damaged byte range and `rig recover`.
"""

from __future__ import annotations

import json
import os
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import numpy as np
from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Schema
from mcap_ros2.decoder import DecoderFactory

from drivers.errors import SessionError, SessionInProgressError, first_line
from drivers.interface import EventPacket, RSFrame
from drivers.session import messages
from drivers.session.chunks import ChunkDamage, ChunkWalker
from drivers.session.in_progress import is_being_written
from drivers.session.recover import survey_session

__all__ = ["SessionReader", "SyncMarker"]

_MAGIC = messages.MCAP_MAGIC


class SyncMarker(NamedTuple):
    """One sync-box pulse: host time (ns, the clock of frames and packets) and the RS camera's own
    time of the edge (ns, its clock; 0 where it did not stamp it)."""

    label: str
    host_time_ns: int
    rs_time_ns: int = 0


class SessionReader:
    """An open session file (keep it open while iterating; close or use `with`)."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        if self.path.is_dir():
            raise SessionError(_not_a_session(self.path))
        try:
            self._file = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        except OSError as error:
            raise SessionError(f"{self.path}: cannot open: {error.strerror}") from None
        if self._file.read(8) != _MAGIC:
            size = self._file.seek(0, os.SEEK_END)
            self._file.seek(max(0, size - 8))
            ends_as_mcap = size >= 16 and self._file.read(8) == _MAGIC
            self._file.close()
            if ends_as_mcap:
                raise SessionError(f"{self.path}: session start is damaged (wrong magic bytes); "
                                   f"`rig recover {self.path} --out fixed.mcap` keeps every intact chunk")
            raise SessionError(_not_a_session(self.path))
        if is_being_written(self.path):  # no summary yet, and none is missing: not damage
            self._file.close()
            raise SessionInProgressError(f"{self.path}: still being recorded (it has no index until the recording "
                                         "ends); wait for it to finish (`rig info` shows what is written so far)")
        self._file.seek(0)
        self._reader = SeekingReader(self._file, validate_crcs=True)  # summary, metadata, attachments
        try:
            self.summary = self._reader.get_summary()
            if self.summary is not None and not self._summary_crc_matches():
                raise ValueError("the summary fails its CRC")
        except Exception as error:  # noqa: BLE001 - a damaged file makes mcap raise almost anything
            self._file.close()
            raise _corrupt(self.path, "index", error) from None
        if self.summary is None:
            self._file.close()
            raise SessionError(f"{self.path}: session has no summary (recording cut short?); "
                               f"`rig recover {self.path} --out fixed.mcap` salvages it")
        self._metadata: dict[str, dict] | None = None
        self._chunks = ChunkWalker(self._file, self.summary)
        self._factory = DecoderFactory()
        self._decoders: dict[int, object] = {}
        self.unchecked_file = False  # no chunk indexes: read linearly, nothing to check against

    def close(self) -> None:
        self._file.close()

    def _summary_crc_matches(self) -> bool:
        """The footer's CRC over the summary section (0: the writer left it out, nothing to check)."""
        self._file.seek(-(8 + 29), os.SEEK_END)
        footer = self._file.read(29)
        start, crc = int.from_bytes(footer[9:17], "little"), int.from_bytes(footer[25:29], "little")
        if crc == 0:
            return True
        self._file.seek(start)
        end = self._file.seek(0, os.SEEK_END) - 8 - 4
        self._file.seek(start)
        return zlib.crc32(self._file.read(end - start)) == crc

    def __enter__(self) -> SessionReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- summary ------------------------------------------------------------------------------
    def topic_counts(self) -> dict[str, int]:
        stats = self.summary.statistics
        counts = stats.channel_message_counts if stats else {}
        return {ch.topic: counts.get(cid, 0) for cid, ch in self.summary.channels.items()}

    def time_range_ns(self) -> tuple[int, int]:
        stats = self.summary.statistics
        return (stats.message_start_time, stats.message_end_time) if stats else (0, 0)

    def metadata(self) -> dict[str, dict]:
        """Every metadata record as name -> {key: value}, JSON values decoded."""
        if self._metadata is None:
            out = {}
            try:
                for record in self._reader.iter_metadata():
                    out[record.name] = {k: _json_or_text(v) for k, v in record.metadata.items()}
            except Exception as error:  # noqa: BLE001 - see _corrupt
                raise _corrupt(self.path, "metadata", error) from None
            self._metadata = out
        return self._metadata

    def losses(self) -> str | None:
        """What `rig recover` recorded as lost from this session (its `recording.recovered`), in words; None
        if nothing was. Calibration and correction say so: they saw only what survived."""
        from drivers.session.header import SessionHeader

        recovered = SessionHeader.read(self).recovered
        if not isinstance(recovered, dict) or not recovered or recovered.get("complete", True):
            return None
        lost = recovered.get("lost")
        what = ", ".join(f"{topic} {n}" for topic, n in sorted(lost.items())) if isinstance(lost, dict) and lost \
            else "an unknown number of messages"
        ranges = len(recovered.get("damage") or [])
        return f"recovered from {recovered.get('source')}, {ranges} damaged ranges: lost {what}"

    def attachment(self, name: str) -> bytes | None:
        try:
            for record in self._reader.iter_attachments():
                if record.name == name:
                    return bytes(record.data)
        except Exception as error:  # noqa: BLE001 - see _corrupt
            raise _corrupt(self.path, "attachments", error) from None
        return None

    def attachment_names(self) -> list[str]:
        return [a.name for a in self.summary.attachment_indexes]

    # --- data ---------------------------------------------------------------------------------
    @property
    def chunks(self) -> ChunkWalker:
        """The checked chunk reader (drivers/session/stream.py seeks with its index)."""
        return self._chunks

    def channel_ids(self, topic: str) -> set[int]:
        return {cid for cid, ch in self.summary.channels.items() if ch.topic == topic}

    def raw_messages(self, topics: list[str] | None = None, *, from_offset: int = 0, to_offset: int | None = None,
                     log_time_range: tuple[int, int] | None = None,
                     ) -> Iterator[tuple[Schema | None, Channel, Message]]:
        """(schema, channel, message) of `topics` (default all) in file order, every chunk checked (chunks.py).

        File order is arrival order. Log-time order could swap two event packets whose host times jitter,
        and EVT 3.0 must be decoded in the order the sensor sent it. `from_offset` and `log_time_range`
        (`to_offset`) and `log_time_range` leave out whole chunks (starting before that byte, at or after
        `to_offset`, not overlapping those log times): the stream seeks so (drivers/session/stream.py).
        """
        channels = self.summary.channels
        wanted = {cid for cid, ch in channels.items() if topics is None or ch.topic in topics}
        try:
            if not self.summary.chunk_indexes:  # no chunks to check: the library reads such a file linearly
                self.unchecked_file = True
                for schema, channel, message in self._reader.iter_messages(topics=topics, log_time_order=False):
                    yield schema, channel, message
                return
            for message in self._chunks.messages(wanted, from_offset=from_offset, to_offset=to_offset,
                                                 log_time_range=log_time_range):
                if log_time_range is not None and not log_time_range[0] <= message.log_time < log_time_range[1]:
                    continue
                channel = channels[message.channel_id]
                yield self.summary.schemas.get(channel.schema_id), channel, message
        except ChunkDamage as damage:
            raise self._damaged(damage) from None
        except SessionError:
            raise
        except Exception as error:  # noqa: BLE001 - see _corrupt
            raise _corrupt(self.path, "data", error) from None

    def verify(self) -> dict[str, int]:
        """Check every chunk not read yet, and every topic's total against the summary; what was checked.

        Returns {"chunks": all, "unchecked": those without a CRC (damage inside them cannot be detected)}.
        Raises SessionError naming the first damaged range.
        """
        if self.summary.chunk_indexes:
            try:
                self._chunks.verify_remaining()
            except ChunkDamage as damage:
                raise self._damaged(damage) from None
        chunks = len(self.summary.chunk_indexes)
        return {"chunks": chunks, "unchecked": len(self._chunks.unchecked) if chunks else 0,
                "unindexed": self.unchecked_file}

    def _damaged(self, damage: ChunkDamage) -> SessionError:
        where = f"bytes {damage.start}..{damage.end}"
        stats = self.summary.statistics
        if damage.time_ns and stats is not None and stats.message_count:
            t0, t1 = ((t - stats.message_start_time) / 1e9 for t in damage.time_ns)
            where += f" ({t0:.3f}..{t1:.3f} s into the session)"
        return SessionError(f"{self.path}: session data is damaged at {where}: {damage.reason}; "
                            f"`rig recover {self.path} --out fixed.mcap` keeps every intact chunk")

    def _decoded(self, topics: list[str], **where) -> Iterator:
        for schema, channel, message in self.raw_messages(topics, **where):
            yield channel.topic, message, self._decode_one(schema, channel, message)

    def _decode_one(self, schema: Schema | None, channel: Channel, message: Message):
        decode = self._decoders.get(channel.id)
        if decode is None:
            decode = self._decoders[channel.id] = self._factory.decoder_for(channel.message_encoding, schema)
            if decode is None:
                raise SessionError(f"{self.path}: {channel.topic} is not CDR with a ros2msg schema "
                                   f"({channel.message_encoding!r}): not a session topic")
        try:
            return decode(message.data)
        except Exception as error:  # noqa: BLE001 - a CRC-less chunk can hold altered bytes
            raise SessionError(f"{self.path}: a {channel.topic} message at log time {message.log_time} does "
                               f"not decode ({type(error).__name__}); `rig recover` cannot mend it") from None

    def frames(self, *, from_offset: int = 0) -> Iterator[RSFrame]:
        """RS frames in recording order (from the chunk at byte `from_offset` on: `SessionStream.frames`)."""
        pending: dict[tuple[int, int], dict] = {}
        for topic, message, decoded in self._decoded([messages.IMAGE_TOPIC, messages.READOUT_TOPIC],
                                                     from_offset=from_offset):
            key = (message.log_time, message.sequence)
            parts = pending.setdefault(key, {})
            parts[topic] = decoded
            if len(parts) == 2:
                del pending[key]
                try:
                    yield messages.frame_from_messages(parts[messages.IMAGE_TOPIC], parts[messages.READOUT_TOPIC])
                except (ValueError, TypeError, AttributeError) as error:
                    raise SessionError(f"{self.path}: bad frame at log time {key[0]}: {error}") from None

    def packets(self) -> Iterator[EventPacket]:
        """Event packets in recording order."""
        for packet, _ in self.packets_with_time_base():
            yield packet

    def packets_with_time_base(self, *, from_offset: int = 0, to_offset: int | None = None,
                               ) -> Iterator[tuple[EventPacket, int]]:
        """Event packets and each one's stored time base (`drivers.time_base`; 0 unknown), from the chunk at
        byte `from_offset` (to the one before `to_offset`)."""
        for schema, channel, message in self.raw_messages([messages.EVENTS_TOPIC], from_offset=from_offset,
                                                          to_offset=to_offset):
            try:
                yield messages.packet_from_cdr(message.data)  # the hot path: no generic field walk
                continue
            except (ValueError, TypeError, UnicodeDecodeError):
                pass  # big-endian or otherwise unusual CDR: the generic decoder says what it is
            decoded = self._decode_one(schema, channel, message)
            try:
                yield messages.packet_from_message(decoded), int(decoded.time_base)
            except (ValueError, TypeError, AttributeError) as error:
                raise SessionError(f"{self.path}: bad event packet at log time {message.log_time}: {error}") from None

    def gs_images(self) -> Iterator[tuple[int, int, np.ndarray]]:
        """Corrected output (`rig correct`'s corrected.mcap): (log time ns, RS-clock ns, uint8 GS image)."""
        for _, message, decoded in self._decoded([messages.GS_IMAGE_TOPIC]):
            try:
                image = messages.image_from_message(decoded)
            except (ValueError, TypeError, AttributeError) as error:
                raise SessionError(f"{self.path}: bad GS image at log time {message.log_time}: {error}") from None
            yield message.log_time, messages.stamp_ns(decoded.header.stamp), image

    def truth_images(self, *, from_offset: int = 0) -> Iterator[tuple[int, np.ndarray]]:
        """Simulated sessions: (RS-clock time in ns, float32 GS image in [0, 1]), from byte `from_offset` on."""
        for _, message, decoded in self._decoded([messages.TRUTH_IMAGE_TOPIC], from_offset=from_offset):
            try:
                image = messages.image_from_message(decoded).astype(np.float32) / 65535.0
            except (ValueError, TypeError, AttributeError) as error:
                raise SessionError(f"{self.path}: bad truth image at log time {message.log_time}: {error}") from None
            yield messages.stamp_ns(decoded.header.stamp), image

    def sync_markers(self) -> list[tuple[str, int]]:
        """Sync-box pulses as (label, host time ns), on the host clock of frames and packets; [] if none."""
        return [(m.label, m.host_time_ns) for m in self.sync_marker_records()]

    def sync_marker_records(self) -> list[SyncMarker]:
        """Sync-box pulses with the RS camera's own stamp of each (0 where it gave none); [] if none."""
        out = []
        for _, message, decoded in self._decoded([messages.MARKER_TOPIC]):
            try:
                # Sessions from before the RS stamp was stored have no rs_time_ns field.
                out.append(SyncMarker(str(decoded.label), int(decoded.host_time_ns),
                                      int(getattr(decoded, "rs_time_ns", 0))))
            except (ValueError, TypeError, AttributeError) as error:
                raise SessionError(f"{self.path}: bad sync marker at log time {message.log_time}: {error}") from None
        return out


def _not_a_session(path: Path) -> str:
    """What a file that is not a session is, as far as its name and first bytes tell, and how to make one."""
    from drivers.raw_header import is_event_file

    if is_event_file(path):
        return (f"{path}: a Prophesee RAW/DAT event recording, not a session (MCAP); make one with "
                f"`rig import --events {path} --out session.mcap` (with --images or --bag for the RS frames)")
    if path.suffix.lower() in (".db3", ".bag") or (path / "metadata.yaml").exists():
        return (f"{path}: a ROS bag, not a session (MCAP); make one with "
                f"`rig import --bag {path} --out session.mcap`")
    if path.is_dir():
        return f"{path}: a folder, not a session file (.mcap)"
    return f"{path}: not a session: not an MCAP file (wrong magic bytes)"


def _corrupt(path: Path, part: str, error: Exception) -> SessionError:
    """A damaged file makes the mcap library raise almost anything (struct, Unicode, zstd, CRC, key errors):
    whatever it is, the user gets one line naming the file, the damaged byte range and `rig recover`;
    our own errors pass through unchanged."""
    if isinstance(error, SessionError):
        return error
    cause = first_line(error, 80, typed=True)
    try:
        survey = survey_session(path)
    except SessionError as unreadable:
        return unreadable
    except Exception:  # noqa: BLE001 - the survey is a courtesy: the original failure is still reported
        survey = None
    if survey is not None and survey.damage:
        more = f" and {len(survey.damage) - 1} more ranges" if len(survey.damage) > 1 else ""
        where = f"damaged at {survey.describe_range(survey.damage[0])}{more}"
    else:
        where = f"corrupt ({cause})"
    return SessionError(f"{path}: session {part} is {where}; "
                        f"`rig recover {path} --out fixed.mcap` keeps every intact chunk")


def _json_or_text(value: str):
    try:
        return json.loads(value)
    except (json.JSONDecodeError, TypeError):
        return value
