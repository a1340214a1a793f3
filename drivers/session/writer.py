"""Write a session: one ROS 2-profile MCAP file (CDR messages, ros2msg schemas), chunked and compressed.

Only the recorder's writer thread calls a `SessionWriter`. Everything other tools need to read
the file without our code is in it: the schemas, the channels, the metadata records
(`rig`, `devices`, `software`, `recording`, and `truth` for simulated sessions) and, once known,
the calibration as an attachment.

The worst-case rig sends about 236 MB/s, more than one thread can serialize, compress, checksum and
write. So the calling thread only serializes (`messages.image_cdr` / `packet_cdr`: no per-field walk)
and fills chunks with the mcap library's own `Writer`; each full chunk is compressed and checksummed
on a worker thread (zstandard, lz4 and zlib release the GIL) and written, in order, by one disk
thread. At most `in_flight` chunks are between the caller and the disk: a SIGKILL loses those and
the chunk being filled, nothing before them (`rig recover` salvages the rest). Every chunk names its
own compression, so `set_compression` can make the next chunks cheaper when the recorder falls
behind; `chunks_by_compression` counts what each got.
"""

from __future__ import annotations

import errno
import json
import mmap
import os
import queue
import threading
import time
import zlib
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import lz4.frame
import numpy as np
import zstandard
from mcap._chunk_builder import ChunkBuilder  # the one the Writer builds its own chunks with
from mcap.data_stream import RecordBuilder
from mcap.records import Chunk, ChunkIndex, MessageIndex, Schema
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter

from drivers.errors import SessionError
from drivers.interface import EventPacket, RSFrame
from drivers.session import messages
from drivers.session.in_progress import hold_write_lock
from drivers.time_base import TimeBaseTracker

__all__ = ["COMPRESSIONS", "SOFTWARE_VERSION", "SessionWriter"]

SOFTWARE_VERSION = "hybrid-rig 0.1.0"
COMPRESSIONS = ("zstd", "lz4", "none")  # also the order in which a recorder that falls behind degrades
DEFAULT_CHUNK_BYTES = 4 << 20
# mcap's own writer compresses at zstd's default level 3; level 1 is about 1.5x faster for 4% more
# bytes on rig data, and compression is most of the work of recording. A 4096-entry hash table
# (hash_log 12 instead of level 1's 14) stays in cache: 15-20% less CPU for 0.5% more bytes.
DEFAULT_ZSTD_LEVEL, DEFAULT_ZSTD_HASH_LOG = 1, 12
DEFAULT_IN_FLIGHT = 6  # chunks compressing or waiting for the disk (about 30 MB, 0.15 s of the worst-case rig)

if not hasattr(McapWriter, "_Writer__finalize_chunk"):  # the one private step _ParallelChunkWriter replaces
    raise ImportError("drivers.session.writer needs mcap's Writer with its chunk step (mcap 1.x); "
                      "install mcap>=1.1,<2")


class _BufferedOutput:
    """The file through the page cache (where O_DIRECT is not available)."""

    def __init__(self, path: Path) -> None:
        self._file = open(path, "wb")  # noqa: SIM115 - closed in close()

    def write(self, data) -> None:
        self._file.write(data)

    def fileno(self) -> int:
        return self._file.fileno()

    def commit(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.close()


class _DirectOutput:
    """The file written with O_DIRECT, past the page cache, in whole aligned blocks.

    Why: on the 2-core build host a buffered write costs about 3 ms of kernel CPU per MB (dd: 3.3 s
    for 1.2 GB) against 0.1 ms with O_DIRECT; at the rig's 236 MB/s that is most of a core. Bytes are
    staged in a page-aligned buffer and written in whole blocks; `commit` also writes the partial
    last block, zero-padded, so a killed process leaves every committed byte in the file (and at
    most a block of zeros after it, which the next commit overwrites and `close` truncates).
    """

    BLOCK = 4096

    def __init__(self, fd: int, staging_bytes: int = 8 << 20) -> None:
        self._fd = fd
        self._buffer = mmap.mmap(-1, staging_bytes)  # anonymous maps are page-aligned, as O_DIRECT needs
        self._view = memoryview(self._buffer)
        self._staged = 0  # bytes in the buffer
        self._at = 0  # file offset of the buffer's first byte (a whole number of blocks)

    @classmethod
    def open(cls, path: Path) -> _DirectOutput | None:
        """None where the OS or the file system has no O_DIRECT (macOS, tmpfs)."""
        flag = getattr(os, "O_DIRECT", 0)
        if not flag:
            return None
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | flag, 0o644)
        except OSError as error:
            if error.errno == errno.EINVAL:
                return None
            raise
        return cls(fd)

    def fileno(self) -> int:
        return self._fd

    def write(self, data) -> None:
        data = memoryview(data).cast("B")
        done, size = 0, len(self._view)
        while done < len(data):
            n = min(len(data) - done, size - self._staged)
            self._view[self._staged:self._staged + n] = data[done:done + n]
            self._staged += n
            done += n
            if self._staged == size:
                self._write_whole_blocks()

    def commit(self) -> None:
        self._write_whole_blocks()
        if self._staged:
            padded = -(-self._staged // self.BLOCK) * self.BLOCK
            self._view[self._staged:padded] = bytes(padded - self._staged)
            self._pwrite(self._view[:padded], self._at)

    def close(self) -> None:
        try:
            self.commit()
            os.ftruncate(self._fd, self._at + self._staged)
        finally:
            os.close(self._fd)
            self._view.release()
            self._buffer.close()

    def _write_whole_blocks(self) -> None:
        whole = self._staged - self._staged % self.BLOCK
        if whole:
            self._pwrite(self._view[:whole], self._at)
            self._at += whole
            rest = bytes(self._view[whole:self._staged])
            self._view[:len(rest)] = rest
            self._staged = len(rest)

    def _pwrite(self, view: memoryview, offset: int) -> None:
        done = 0
        while done < len(view):
            try:
                done += os.pwrite(self._fd, view[done:], offset + done)
            except OSError as error:
                import fcntl  # only where O_DIRECT exists, which is also where fcntl does

                flags = fcntl.fcntl(self._fd, fcntl.F_GETFL)
                if error.errno != errno.EINVAL or not flags & os.O_DIRECT:
                    raise
                # A file system that took O_DIRECT at open but refuses the write: go through the cache.
                fcntl.fcntl(self._fd, fcntl.F_SETFL, flags & ~os.O_DIRECT)


def _open_output(path: Path):
    output = _DirectOutput.open(path) or _BufferedOutput(path)
    hold_write_lock(output.fileno())  # readers say "still being recorded", not "cut short" (in_progress.py)
    return output


class _Compressor:
    """Compresses one chunk and checksums its uncompressed bytes; runs on worker threads."""

    def __init__(self, zstd_level: int, zstd_hash_log: int | None) -> None:
        extra = {} if zstd_hash_log is None else {"hash_log": zstd_hash_log}
        self._params = zstandard.ZstdCompressionParameters.from_level(zstd_level, **extra)
        self._local = threading.local()  # a ZstdCompressor is not thread-safe: one per worker

    def __call__(self, data: bytes, compression: str) -> tuple[bytes, int]:
        crc = zlib.crc32(data)
        if compression == "zstd":
            zstd = getattr(self._local, "zstd", None)
            if zstd is None:
                zstd = self._local.zstd = zstandard.ZstdCompressor(compression_params=self._params)
            return zstd.compress(data), crc
        if compression == "lz4":
            return lz4.frame.compress(data), crc
        return data, crc


class _PendingChunk:
    def __init__(self, result: Future, compression: str, start: int, end: int, size: int,
                 indexes: list[MessageIndex]) -> None:
        self.result, self.compression = result, compression
        self.start, self.end, self.size, self.indexes = start, end, size, indexes


class _Disk:
    """The file behind mcap's Writer, written by one thread in the order records were made.

    mcap's Writer sees a stream with `write` and `tell`. Records it builds itself (header, schemas,
    metadata, attachments, summary) are queued as bytes; chunks are queued as they are being
    compressed and written once done. `tell` waits until everything queued is on disk (mcap asks for
    it only for metadata, attachments and the summary). A write error is kept and raised to the caller
    at its next write or `tell`; after one, the thread discards what it gets so nobody waits forever.
    """

    def __init__(self, output, on_chunk) -> None:
        self._output = output
        self._on_chunk = on_chunk
        self._queue: queue.Queue = queue.Queue()
        self._offset = 0
        self.error: OSError | None = None
        self._thread = threading.Thread(target=self._run, name="rig-disk", daemon=True)
        self._thread.start()

    def write(self, data: bytes) -> None:
        self._raise()
        if data:
            self._queue.put(data)

    def put_chunk(self, chunk: _PendingChunk) -> None:
        self._raise()
        self._queue.put(chunk)

    def tell(self) -> int:
        self._wait(commit=False)
        return self._offset

    def flush(self) -> None:
        self._wait(commit=True)

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join()

    def _wait(self, *, commit: bool) -> None:
        done = threading.Event()
        self._queue.put((done, commit))
        done.wait()
        self._raise()

    def _raise(self) -> None:
        if self.error is not None:
            raise OSError(self.error.errno, self.error.strerror or str(self.error))

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            try:
                if isinstance(item, tuple):  # a caller waiting until everything before is written
                    if item[1] and self.error is None:
                        self._output.commit()
                elif isinstance(item, _PendingChunk):
                    self._write_chunk(item)
                elif self.error is None:
                    self._put(item)
            except Exception as error:  # noqa: BLE001 - kept for the caller; this thread must go on
                if not isinstance(error, OSError):
                    error = OSError(errno.EIO, f"{type(error).__name__}: {error}")
                self.error = self.error or error
            finally:
                if isinstance(item, _PendingChunk):
                    self._on_chunk(None)
                elif isinstance(item, tuple):
                    item[0].set()

    def _put(self, data: bytes) -> None:
        self._output.write(data)
        self._offset += len(data)

    def _write_chunk(self, pending: _PendingChunk) -> None:
        data, crc = pending.result.result()
        if self.error is not None:
            return
        chunk = Chunk(compression="" if pending.compression == "none" else pending.compression, data=data,
                      message_start_time=pending.start, message_end_time=pending.end, uncompressed_crc=crc,
                      uncompressed_size=pending.size)
        records = RecordBuilder()
        chunk.write(records)
        chunk_start, chunk_length = self._offset, records.count
        offsets = {}
        for index in pending.indexes:
            offsets[index.channel_id] = chunk_start + records.count
            index.write(records)
        blob = records.end()
        self._put(blob)
        # Each chunk reaches the file whole before the next one starts: a killed process loses none of it.
        self._output.commit()
        self._on_chunk(ChunkIndex(
            message_start_time=pending.start, message_end_time=pending.end, chunk_start_offset=chunk_start,
            chunk_length=chunk_length, message_index_offsets=offsets,
            message_index_length=len(blob) - chunk_length, compression=chunk.compression,
            compressed_size=len(data), uncompressed_size=pending.size))


class _ParallelChunkWriter(McapWriter):
    """mcap's Writer with its one chunk step (compress, checksum, write, index) moved off the caller, and
    one chunk being filled per lane (`use_lane`): frames and events fill chunks of their own, so a
    reader finds frames without decompressing events (MCAP allows chunks whose times overlap).

    Everything else (records, statistics, message indexes, summary, footer) is the library's.
    """

    def __init__(self, output, *, chunk_size: int, compression: str, zstd_level: int, zstd_hash_log: int | None,
                 workers: int, in_flight: int) -> None:
        self.compression = compression
        self._disk = _Disk(output, self._chunk_written)
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="rig-compress")
        self._compress = _Compressor(zstd_level, zstd_hash_log)
        self._slots = threading.BoundedSemaphore(in_flight)
        self._count_lock = threading.Lock()
        self._in_flight = 0
        self.chunks_by_compression: dict[str, int] = {}
        # The library's own compression is never used: chunks are compressed by _Compressor.
        super().__init__(self._disk, chunk_size=chunk_size, compression=CompressionType.NONE)
        self._lanes: dict[str, ChunkBuilder] = {}

    def use_lane(self, lane: str) -> None:
        """Messages (and channels) added from now on go to `lane`'s chunk."""
        builder = self._lanes.get(lane)
        if builder is None:
            if not self._lanes:  # the library's own builder is the first lane
                builder = self._Writer__chunk_builder
            else:
                builder = ChunkBuilder()
                for schema in self._Writer__schemas.values():  # every lane's first chunk defines them
                    builder.add_schema(schema)
            self._lanes[lane] = builder
        self._Writer__chunk_builder = builder

    def _Writer__maybe_finalize_chunk(self) -> None:  # noqa: N802 - overrides mcap's private size check
        builder = self._Writer__chunk_builder
        if builder and builder.count > self._Writer__chunk_size:
            self._finalize_lanes()

    def _finalize_lanes(self) -> None:
        """Close every lane's chunk, the current one last: when one lane fills a chunk the others close theirs
        too, so a killed recorder loses no more of a slow lane (frames) than of the fast one (events)."""
        current = self._Writer__chunk_builder
        for builder in [b for b in self._lanes.values() if b is not current] + [current]:
            self._Writer__chunk_builder = builder
            self._Writer__finalize_chunk()
        self._Writer__chunk_builder = current

    def flush(self) -> None:
        self._finalize_lanes()
        super().flush()

    def finish(self) -> None:
        self._finalize_lanes()
        super().finish()

    def _Writer__finalize_chunk(self) -> None:  # noqa: N802 - overrides mcap's private chunk step
        builder = self._Writer__chunk_builder
        if not builder or builder.num_messages == 0:
            return
        self._slots.acquire()  # first, so an interrupt here leaves the chunk whole for the next call
        with self._count_lock:
            self._in_flight += 1
        try:
            self._Writer__flush()  # records made before this chunk go to the disk before it (or raise its error)
            data = builder.end()
            indexes = list(builder.message_indices.values()) if self._Writer__index_types & IndexType.MESSAGE else []
            compression = self.compression
            pending = _PendingChunk(self._pool.submit(self._compress, data, compression), compression,
                                    builder.message_start_time, builder.message_end_time, len(data), indexes)
            builder.reset()
            self._Writer__statistics.chunk_count += 1
            self.chunks_by_compression[compression] = self.chunks_by_compression.get(compression, 0) + 1
            self._disk.put_chunk(pending)
        except BaseException:
            self._chunk_written(None)  # the disk thread never got this chunk: free its slot
            raise

    def _chunk_written(self, index: ChunkIndex | None) -> None:
        """From the disk thread: a chunk's index once on disk, then None when its slot is free."""
        if index is None:
            with self._count_lock:
                self._in_flight -= 1
            self._slots.release()
        elif self._Writer__index_types & IndexType.CHUNK:
            self._Writer__chunk_indices.append(index)

    def in_flight(self) -> int:
        with self._count_lock:
            return self._in_flight

    def close(self) -> None:
        """Stop the threads (after `finish`, or after a failure) and close the file."""
        self._pool.shutdown(wait=True)
        self._disk.close()


class SessionWriter:
    """An open session file.

    Args:
        path: the .mcap file to create (an existing file is replaced).
        compression: "zstd" (default), "lz4" or "none": the chunks' compression until `set_compression`.
        chunk_bytes: uncompressed chunk size.
        zstd_level, zstd_hash_log: this writer's zstd settings (other writers in the process are
            unaffected); hash_log None takes the level's own.
        workers: compression threads (default: one per CPU, 2 to 4).
        in_flight: chunks compressing or waiting for the disk before `write_*` waits; a crash loses
            at most these and the chunk being filled.
        seekable: False writes the file as sessions before the `seek` record were written (frames and
            events in one lane, no time bases): what an old session looks like, for comparisons.
    """

    def __init__(self, path: str | os.PathLike, *, compression: str = "zstd",
                 chunk_bytes: int = DEFAULT_CHUNK_BYTES, zstd_level: int = DEFAULT_ZSTD_LEVEL,
                 zstd_hash_log: int | None = DEFAULT_ZSTD_HASH_LOG, workers: int | None = None,
                 in_flight: int = DEFAULT_IN_FLIGHT, seekable: bool = True) -> None:
        if compression not in COMPRESSIONS:
            raise ValueError(f"SessionWriter: compression must be one of {', '.join(COMPRESSIONS)}, "
                             f"not {compression!r}")
        self.path = Path(path)
        self.compression = compression
        try:
            self._output = _open_output(self.path)  # closed in finish()
        except OSError as error:
            raise SessionError(f"{self.path}: cannot create the session file: {error.strerror}") from None
        workers = workers or max(2, min(4, os.cpu_count() or 1))
        self._writer = _ParallelChunkWriter(self._output, chunk_size=chunk_bytes, compression=compression,
                                            zstd_level=zstd_level, zstd_hash_log=zstd_hash_log, workers=workers,
                                            in_flight=in_flight)
        self._writer.start(profile="ros2", library=f"{SOFTWARE_VERSION} on mcap's Writer")
        self._schemas: dict[str, Schema] = {}
        self._channels: dict[str, int] = {}
        for name, text in messages.MSGDEFS.items():
            data = text.encode()
            self._schemas[name] = Schema(id=self._writer.register_schema(name, SchemaEncoding.ROS2, data),
                                         name=name, encoding=SchemaEncoding.ROS2, data=data)
        created = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        self._writer.add_metadata("software", {"version": SOFTWARE_VERSION, "created": created})
        # What lets a reader seek (drivers/session/stream.py): without this record it reads from the start.
        if seekable:
            self._writer.add_metadata(messages.SEEK_RECORD, messages.SEEK_FORMAT)
        self._seekable = seekable
        self._time_bases: TimeBaseTracker | None = None
        self.closed = False

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.finish()

    # --- messages -----------------------------------------------------------------------------
    def _channel(self, topic: str, type_name: str) -> int:
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._channels[topic] = self._writer.register_channel(
                topic, MessageEncoding.CDR, self._schemas[type_name].id)
        return channel

    def _write(self, topic: str, type_name: str, data: bytes, t: int, sequence: int = 0) -> None:
        self._writer.use_lane(messages.lane(topic) if self._seekable else "all")
        self._writer.add_message(self._channel(topic, type_name), t, data, t, sequence & 0xFFFFFFFF)

    def write_frame(self, frame: RSFrame, *, log_time_ns: int | None = None) -> None:
        # Log time is when the host got the data: one clock for every topic, so players interleave them.
        t = (frame.host_time_ns or frame.exposure_start_ns) if log_time_ns is None else log_time_ns
        image = messages.image_cdr(frame.image, frame.pixel_format, frame.exposure_start_ns, "rs")
        readout = messages.readout_message(frame)
        self._write(messages.IMAGE_TOPIC, messages.IMAGE_TYPE, image, t, frame.frame_id)
        self._write(messages.READOUT_TOPIC, messages.READOUT_TYPE, messages.message_cdr(messages.READOUT_TYPE, readout),
                    t, frame.frame_id)

    def write_packet(self, packet: EventPacket, *, log_time_ns: int | None = None) -> None:
        t = packet.host_time_ns if log_time_ns is None else log_time_ns
        if self._time_bases is None:
            self._time_bases = TimeBaseTracker(str(packet.encoding).upper())
        time_base = self._time_bases.advance(packet.data) if self._seekable else 0
        self._write(messages.EVENTS_TOPIC, messages.EVENTS_TYPE, messages.packet_cdr(packet, time_base), t,
                    packet.seq)

    def write_truth_image(self, image: np.ndarray, rs_time_ns: int, log_time_ns: int) -> None:
        """A simulated GS truth image (float linear intensity in [0, 1], mono or RGB) at a time on the RS clock.

        Colour stays colour (rgb16), so a report can show the truth beside colour RS and GS frames.
        """
        counts = np.rint(np.clip(image, 0, 1) * 65535).astype(np.uint16)
        encoding = "rgb16" if counts.ndim == 3 else "mono16"
        self._write(messages.TRUTH_IMAGE_TOPIC, messages.IMAGE_TYPE,
                    messages.image_cdr(counts, encoding, rs_time_ns, "truth"), log_time_ns)

    def write_marker(self, label: str, host_time_ns: int, rs_time_ns: int = 0) -> None:
        """A sync-box pulse ("start", "stop") at a host time (time.time_ns, the clock of frames and packets),
        with the RS camera's own stamp of the edge where it gave one (0: none)."""
        message = messages.marker_message(label, host_time_ns, rs_time_ns)
        self._write(messages.MARKER_TOPIC, messages.MARKER_TYPE, messages.message_cdr(messages.MARKER_TYPE, message),
                    host_time_ns)

    # --- compression --------------------------------------------------------------------------
    def set_compression(self, compression: str) -> None:
        """The compression of the chunks started from now on (each MCAP chunk names its own)."""
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {', '.join(COMPRESSIONS)}, not {compression!r}")
        self._writer.compression = compression

    @property
    def current_compression(self) -> str:
        return self._writer.compression

    def chunks_by_compression(self) -> dict[str, int]:
        return dict(self._writer.chunks_by_compression)

    def in_flight(self) -> int:
        """Chunks compressing or waiting for the disk now."""
        return self._writer.in_flight()

    # --- records ------------------------------------------------------------------------------
    def add_metadata(self, name: str, values: dict) -> None:
        """A metadata record; values are stored as JSON text (MCAP metadata holds strings)."""
        self._writer.add_metadata(name, {k: v if isinstance(v, str) else json.dumps(v) for k, v in values.items()})

    def add_attachment(self, name: str, data: bytes, media_type: str = "application/json") -> None:
        now = time.time_ns()
        self._writer.add_attachment(create_time=now, log_time=now, name=name, media_type=media_type, data=data)

    def flush(self) -> None:
        """Write the chunk being filled (a short one) and wait until everything is on disk."""
        self._writer.flush()

    def finish(self) -> None:
        """Write the last chunk, the summary and index, and close the file."""
        if self.closed:
            return
        self.closed = True
        try:
            self._writer.finish()
        finally:
            try:
                self._writer.close()
            finally:
                self._output.close()
