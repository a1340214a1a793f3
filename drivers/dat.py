"""Legacy Metavision/ATIS `.dat` files.

A `% key value` text header, then one byte of event type and one of event size, then
fixed-size records. A file without the header, of another event type or size, or with a
geometry no sensor has is refused (random bytes must not decode as events). Event2D (type 0)
and EventCD (type 12) records are 8 bytes: uint32 t (us), uint32 with x in bits 0..13, y in
14..27, polarity in bit 28. The 32-bit time wraps after about 71.6 minutes; we unwrap it.
Trigger files (type 14) hold (p, t, id).
Source: OpenEB metavision_core/event_io/dat_tools.py and DAT_helper.h.
"""

from __future__ import annotations

import warnings

import numpy as np

from drivers.errors import DecodeError, TruncatedDataWarning
from drivers.events import EVENT_DTYPE, TRIGGER_DTYPE, EventData
from drivers.raw_header import split_header_lines

__all__ = ["decode_dat"]

_CD_TYPES = (0, 12)
_TRIGGER_TYPE = 14
_RECORD_CD = np.dtype([("t", "<u4"), ("data", "<u4")])
_RECORD_TRIGGER = np.dtype({"names": ["p", "t", "id"], "formats": ["<i2", "<i8", "<i2"],
                            "offsets": [0, 8, 16], "itemsize": 24})


_MAX_SIDE = 1 << 14  # x and y are 14-bit fields


def _geometry(fields: dict[str, str], source: object) -> tuple[int | None, int | None]:
    def number(key: str) -> int | None:
        value = fields.get(key) or fields.get(key.lower())
        if not value:
            return None
        try:
            side = int(value)
        except ValueError:
            raise DecodeError(source, f"DAT header {key} {value[:20]!r} is not a whole number") from None
        if not 0 < side <= _MAX_SIDE:
            raise DecodeError(source, f"DAT header {key} {side} is impossible (1 to {_MAX_SIDE} pixels)")
        return side
    return number("Width"), number("Height")


def decode_dat(data: bytes, source: object = None) -> EventData:
    """Decode a whole `.dat` file held in memory.

    Geometry comes from the `% Width` / `% Height` lines; files without them (N-CARS) get the
    smallest geometry that holds their events.
    """
    fields, offset = split_header_lines(data)
    if not data.startswith(b"% "):
        # Metavision and N-CARS write a header; without one any bytes would "decode" (issue 19).
        raise DecodeError(source, "header-less file: a DAT recording starts with '% ' header lines")
    if len(data) < offset + 2:
        raise DecodeError(source, "DAT file ends before its event type and size bytes")
    ev_type, ev_size = data[offset], data[offset + 1]
    offset += 2
    if ev_type in _CD_TYPES:
        record = _RECORD_CD
    elif ev_type == _TRIGGER_TYPE:
        record = _RECORD_TRIGGER
    else:
        raise DecodeError(source, f"DAT event type {ev_type} is not supported (CD types 0 and 12, trigger 14)")
    if ev_size != record.itemsize:
        raise DecodeError(source, f"DAT event type {ev_type} should have {record.itemsize}-byte records, "
                                  f"header says {ev_size}")
    payload = len(data) - offset
    n = payload // record.itemsize
    trailing = payload - n * record.itemsize
    if trailing:
        warnings.warn(f"{source}: DAT file ends mid-record; kept {n} complete events, "
                      f"ignored {trailing} trailing bytes", TruncatedDataWarning, stacklevel=2)
    raw = np.frombuffer(data, record, count=n, offset=offset)
    width, height = _geometry(fields, source)
    cd = np.zeros(0, EVENT_DTYPE)
    triggers = np.zeros(0, TRIGGER_DTYPE)
    dropped = 0
    if record is _RECORD_CD:
        t = raw["t"].astype(np.int64)
        # Unwrap the 32-bit clock: each large backward step is one wrap.
        wraps = np.cumsum(np.diff(t, prepend=t[:1]) < -(1 << 31))
        cd = np.empty(n, EVENT_DTYPE)
        cd["t"] = t + (wraps.astype(np.int64) << 32)
        cd["x"] = raw["data"] & 0x3FFF
        cd["y"] = (raw["data"] >> 14) & 0x3FFF
        cd["p"] = (raw["data"] >> 28) & 1
        if width is None or height is None:
            width = int(cd["x"].max()) + 1 if n else 1
            height = int(cd["y"].max()) + 1 if n else 1
        inside = (cd["x"] < width) & (cd["y"] < height)
        dropped = int(n - inside.sum())
        if dropped:
            cd = cd[inside]
    else:
        triggers = raw.astype(TRIGGER_DTYPE)
        width, height = width or 0, height or 0
    return EventData(cd=cd, triggers=triggers, width=width, height=height, encoding="DAT",
                     header=fields, dropped=dropped, trailing_bytes=trailing)
