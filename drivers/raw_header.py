"""Prophesee RAW file headers: parse the `% key value` lines and resolve encoding and geometry.

A RAW file is an ASCII header, then the EVT words exactly as the camera sent them. Each header
line is "% key value\\n"; "% end" closes the header, and older files simply stop at the first
line that does not start with "% ". Files written before Metavision 4 have no `format` key:
their encoding comes from the legacy `evt` key and their geometry from `system_ID`, the way
OpenEB's `PseeRawFileHeader::check_header` does it.
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass, field

from drivers.codecs import CODECS, NAMES, WRITABLE, codec_named
from drivers.errors import DecodeError

__all__ = ["RawHeader", "format_raw_header", "is_event_file", "parse_raw_header"]

_LEGACY_EVT = {c.evt: c.name for c in CODECS.values()}  # "3.0" -> "EVT3"
_PROPHESEE = "Prophesee"
# OpenEB: EVT 2.1 files from Prophesee systems older than EVK2 Saphir (0x37) default to the
# swapped-halves ("legacy") word order.
_FIRST_LITTLE_ENDIAN_SYSTEM = 0x37

# system_ID -> (encoding, width, height), from OpenEB's system_id_map (legacy files only).
_SYSTEMS = {
    0x15: ("EVT2", 640, 480), 0x1C: ("EVT2", 640, 480), 0x1A: ("EVT2", 1280, 720),
    0x17: ("EVT2", 640, 480), 0x97: ("EVT2", 640, 480), 0x19: ("EVT2", 640, 480),
    0x99: ("EVT2", 640, 480), 0x1D: ("EVT2", 640, 480), 0x23: ("EVT2", 640, 480),
    0x1E: ("EVT3", 1280, 720), 0x2E: ("EVT3", 1280, 720), 0x21: ("EVT2", 640, 480),
    0xA1: ("EVT2", 640, 480), 0x22: ("EVT2", 640, 480), 0xA2: ("EVT2", 640, 480),
    0x29: ("EVT2", 640, 480), 0x1F: ("EVT2", 1280, 720), 0x27: ("EVT2", 1280, 720),
    0x28: ("EVT3", 640, 480), 0x30: ("EVT3", 1280, 720), 0x31: ("EVT3", 1280, 720),
    0x32: ("EVT3", 1280, 720),
}
_MAX_HEADER_BYTES = 1 << 16


@dataclass(frozen=True)
class RawHeader:
    """A parsed RAW header.

    Attributes:
        fields: every `% key value` line, in file order.
        encoding: "EVT3", "EVT2" or "EVT21".
        width, height: sensor geometry in pixels.
        endianness: "little", or "legacy" for EVT 2.1 words sent as swapped 32-bit halves.
        data_offset: byte offset of the first event word.
    """

    fields: dict[str, str] = field(default_factory=dict)
    encoding: str = "EVT3"
    width: int = 0
    height: int = 0
    endianness: str = "little"
    data_offset: int = 0


def _is_text(line: bytes) -> bool:
    # Binary event words may start with "% " by chance; real header lines are printable ASCII.
    return all(32 <= b < 127 or b in (9, 13) for b in line)


def split_header_lines(data: bytes) -> tuple[dict[str, str], int]:
    """Read `% key value` lines from the start of `data`.

    Returns:
        (fields, data_offset): the key/value pairs and where the payload starts.
    """
    fields: dict[str, str] = {}
    pos = 0
    while data.startswith(b"% ", pos):
        end = data.find(b"\n", pos)
        if end < 0 or end - pos > 4096 or not _is_text(data[pos:end]):
            break
        words = data[pos + 2:end].decode("ascii").split()
        pos = end + 1
        if not words:
            continue
        if words == ["end"]:
            break
        fields[words[0]] = " ".join(words[1:])
    return fields, pos


def _parse_format(value: str) -> tuple[str, dict[str, str]]:
    name, *opts = value.split(";")
    options = {}
    for opt in opts:
        key, _, val = opt.partition("=")
        options[key.strip()] = val.strip()
    return name.strip().upper(), options


def _to_int(value: str | None, what: str, source: object) -> int | None:
    if value is None or value == "":
        return None
    try:
        return int(value, 0)
    except ValueError:
        raise DecodeError(source, f"header {what} {value!r} is not a number") from None


def is_event_file(path) -> bool:
    """Whether the file starts as a Prophesee RAW or DAT file does: with `% key value` header lines.

    A cheap sniff (one read, no decoding) so that a tool given the wrong kind of file can say which it got.
    """
    try:
        with open(path, "rb") as f:
            head = f.read(_MAX_HEADER_BYTES)
    except OSError:
        return False
    return bool(split_header_lines(head)[0])


def parse_raw_header(data: bytes, source: object = None) -> RawHeader:
    """Parse the header at the start of `data` (the first few KiB of a RAW file suffice).

    Raises:
        DecodeError: no header, an unknown encoding, or no way to tell the geometry.
    """
    fields, offset = split_header_lines(data[:_MAX_HEADER_BYTES])
    if not fields:
        raise DecodeError(source, "no RAW header ('% key value' lines): cannot tell the event encoding")
    integrators = {fields.get(k) for k in ("camera_integrator_name", "plugin_integrator_name")} - {None}
    if not integrators and "integrator_name" in fields:
        integrators = {fields["integrator_name"]}
    is_prophesee = not integrators or integrators == {_PROPHESEE}
    system_id = _to_int(fields.get("system_ID"), "system_ID", source)
    system = _SYSTEMS.get(system_id) if is_prophesee and system_id is not None else None

    options: dict[str, str] = {}
    if "format" in fields:
        encoding, options = _parse_format(fields["format"])
    elif fields.get("evt") in _LEGACY_EVT:
        encoding = _LEGACY_EVT[fields["evt"]]
    elif system is not None:
        encoding = system[0]
    else:
        raise DecodeError(source, "header has no 'format' or 'evt' key and no known system_ID: "
                                  "cannot tell the event encoding")
    if codec_named(encoding) is None:
        raise DecodeError(source, f"unsupported event encoding {encoding!r} (known: {', '.join(NAMES)})")

    width = _to_int(options.get("width"), "width", source)
    height = _to_int(options.get("height"), "height", source)
    if "geometry" in fields:
        w_str, _, h_str = fields["geometry"].lower().partition("x")
        gw, gh = _to_int(w_str, "geometry", source), _to_int(h_str, "geometry", source)
        if not gw or not gh:
            raise DecodeError(source, f"header geometry {fields['geometry']!r} is not WIDTHxHEIGHT")
        if (width is not None and width != gw) or (height is not None and height != gh):
            raise DecodeError(source, f"header geometry {gw}x{gh} disagrees with format {fields['format']!r}")
        width, height = gw, gh
    if width is None or height is None:
        if system is None:
            raise DecodeError(source, "header gives no geometry (no width/height in 'format', no 'geometry', "
                                      "no known system_ID)")
        width, height = system[1], system[2]
    if not (0 < width <= 2048 and 0 < height <= 2048):
        raise DecodeError(source, f"geometry {width}x{height} is outside what EVT formats can address (2048)")

    endianness = options.get("endianness") or fields.get("endianness") or ""
    if encoding == "EVT21" and not endianness:
        old_system = is_prophesee and bool(system_id) and system_id < _FIRST_LITTLE_ENDIAN_SYSTEM
        endianness = "legacy" if old_system else "little"
    endianness = endianness or "little"
    if endianness not in ("little", "legacy"):
        raise DecodeError(source, f"unknown endianness {endianness!r} (expected 'little' or 'legacy')")
    return RawHeader(fields=fields, encoding=encoding, width=width, height=height,
                     endianness=endianness, data_offset=offset)


def format_raw_header(encoding: str, width: int, height: int, extra: dict[str, str] | None = None) -> bytes:
    """A header Metavision accepts: sorted `% key value` lines, modern and legacy keys, `% end`."""
    entry = codec_named(encoding)
    if entry is None or not entry.writable:
        raise ValueError(f"format_raw_header: can only write {' or '.join(WRITABLE)}, not {encoding!r}")
    fields = {
        "camera_integrator_name": _PROPHESEE,
        "date": _dt.datetime.now().strftime("%Y-%m-%d %H:%M:%S"),
        "evt": entry.evt,
        "format": f"{encoding};height={height};width={width}",
        "geometry": f"{width}x{height}",
        # Metavision hands a file to the Prophesee plugin by this name.
        "plugin_integrator_name": _PROPHESEE,
    }
    fields.update(extra or {})
    lines = [f"% {k} {v}\n" for k, v in sorted(fields.items()) if "\n" not in f"{k}{v}"]
    return ("".join(lines) + "% end\n").encode("ascii", errors="replace")
