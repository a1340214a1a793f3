"""Read and write Prophesee event files: RAW (EVT 3.0, 2.0, 2.1) and legacy DAT.

`read_events` decodes a whole file, `iter_events` streams it in bounded memory, `write_raw`
writes a RAW file Metavision can open. The file kind comes from the suffix (.raw, .dat) or,
for other names, from what the header says; an unrecognisable file is an error, never a guess.
"""

from __future__ import annotations

import os
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from drivers.codecs import codec_named
from drivers.dat import decode_dat
from drivers.errors import DecodeError, TruncatedDataWarning
from drivers.events import EventData, empty_events, empty_triggers
from drivers.raw_header import RawHeader, format_raw_header, parse_raw_header, split_header_lines
from drivers.stream_decoder import StreamDecoder
from drivers.stream_encoder import StreamEncoder

__all__ = ["DEFAULT_CHUNK_BYTES", "iter_events", "read_events", "read_raw_header", "write_raw"]

_HEAD_BYTES = 1 << 16
_RAW_KEYS = {"format", "evt", "system_ID", "geometry", "plugin_name"}
# 256 KiB: a chunk's decoded events (~1.5 MB) stay in cache; 4 MiB chunks decoded EVT3 at 1.5x
# faery, 64 KiB to 1 MiB at about 2x or more (benchmarks/bench_decode.py, issue 19).
DEFAULT_CHUNK_BYTES = 1 << 18


def _file_kind(path: Path, head: bytes) -> str:
    suffix = path.suffix.lower()
    if suffix in (".raw", ".dat"):
        return suffix[1:].upper()
    fields, _ = split_header_lines(head)
    if _RAW_KEYS & set(fields):
        return "RAW"
    if fields:
        return "DAT"
    raise DecodeError(path, "not a Prophesee RAW or DAT file (no recognisable header)")


def _read_head(path: Path) -> bytes:
    with open(path, "rb") as f:
        return f.read(_HEAD_BYTES)


def read_raw_header(path: str | os.PathLike) -> RawHeader:
    """Parse only the header of a RAW file."""
    path = Path(path)
    return parse_raw_header(_read_head(path), path)


def _warn_truncated(path: Path, kept: int, trailing: int) -> None:
    warnings.warn(f"{path}: file ends mid-word; kept {kept} complete events, ignored {trailing} trailing bytes",
                  TruncatedDataWarning, stacklevel=3)


def _decoder_for(header: RawHeader) -> StreamDecoder:
    return codec_named(header.encoding).decoder(header.width, header.height, header.endianness)


def read_events(path: str | os.PathLike) -> EventData:
    """Decode a whole RAW or DAT file.

    Returns:
        EventData with `.cd`, `.triggers`, `.width`, `.height`, `.encoding`, `.header`.

    Raises:
        DecodeError: unknown format, no header, no geometry.
        FileNotFoundError: no such file.
    Warns:
        TruncatedDataWarning: the file ends mid-word; every complete event is returned.
    """
    path = Path(path)
    data = path.read_bytes()
    kind = _file_kind(path, data[:_HEAD_BYTES])
    if kind == "DAT":
        return decode_dat(data, path)
    header = parse_raw_header(data[:_HEAD_BYTES], path)
    decoder = _decoder_for(header)
    cd, triggers = decoder.decode(memoryview(data)[header.data_offset:])
    if decoder.pending_bytes:
        _warn_truncated(path, len(cd), decoder.pending_bytes)
    return EventData(cd=cd, triggers=triggers, width=header.width, height=header.height,
                     encoding=header.encoding, header=header.fields, dropped=decoder.dropped,
                     trailing_bytes=decoder.pending_bytes)


def iter_events(path: str | os.PathLike, *, chunk_bytes: int = DEFAULT_CHUNK_BYTES) -> Iterator[EventData]:
    """Stream a RAW file in chunks of about `chunk_bytes`, in memory bounded by the chunk size.

    Each yielded EventData holds the events decoded from one chunk (possibly none); `dropped`
    counts that chunk's out-of-geometry events. Concatenated, the chunks equal `read_events`.
    A file that ends mid-word warns and ends with an empty chunk whose `trailing_bytes` says
    how many bytes were left.
    DAT files, a legacy format of small files, are decoded whole and yielded in slices.
    """
    if chunk_bytes < 1:
        raise ValueError(f"iter_events: chunk_bytes must be positive, got {chunk_bytes}")
    path = Path(path)
    head = _read_head(path)
    if _file_kind(path, head) == "DAT":
        whole = read_events(path)
        step = max(chunk_bytes // 8, 1)
        for i in range(0, max(len(whole.cd), 1), step):
            first = i == 0
            yield EventData(cd=whole.cd[i:i + step], triggers=whole.triggers if first else empty_triggers(),
                            width=whole.width, height=whole.height, encoding="DAT", header=whole.header,
                            dropped=whole.dropped if first else 0,
                            trailing_bytes=whole.trailing_bytes if first else 0)
        return
    header = parse_raw_header(head, path)
    decoder = _decoder_for(header)
    kept = 0
    with open(path, "rb") as f:
        f.seek(header.data_offset)
        while chunk := f.read(chunk_bytes):
            before = decoder.dropped
            cd, triggers = decoder.decode(chunk)
            kept += len(cd)
            yield EventData(cd=cd, triggers=triggers, width=header.width, height=header.height,
                            encoding=header.encoding, header=header.fields, dropped=decoder.dropped - before)
    if decoder.pending_bytes:
        _warn_truncated(path, kept, decoder.pending_bytes)
        # A last, empty chunk tells stream consumers how much was lost.
        yield EventData(cd=empty_events(), triggers=empty_triggers(), width=header.width,
                        height=header.height, encoding=header.encoding, header=header.fields,
                        trailing_bytes=decoder.pending_bytes)


def write_raw(path: str | os.PathLike, cd: np.ndarray, triggers: np.ndarray | None = None, *,
              encoding: str = "EVT3", width: int, height: int, header: dict[str, str] | None = None) -> Path:
    """Write events as a RAW file (EVT 3.0 or EVT 2.0) with a header Metavision accepts.

    The file appears complete or not at all (written beside, then renamed).

    Args:
        cd: CD events (`EVENT_DTYPE` or any structured array with x, y, p, t), sorted by t.
        triggers: trigger events (`TRIGGER_DTYPE`), sorted by t, or None.
        encoding: "EVT3" or "EVT2".
        width, height: sensor geometry written to the header.
        header: extra `% key value` fields (serial_number, ...).
    """
    path = Path(path)
    encoder = StreamEncoder(encoding, width=width, height=height)
    payload = encoder.encode(cd, triggers)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent or ".")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(format_raw_header(encoding, width, height, header))
            f.write(payload)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
