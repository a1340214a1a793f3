"""The words every layer shares, in one place (in the manner of mcap's `well_known`).

- `Role` (here): which side of the rig a camera is, spelled one way: "rs" and "events" (the keys of a
  session's `devices` record and what backends are opened as).
- `drivers.codecs`: `CODECS`, one entry per `EventEncoding` with its names, word size, decoder, encoder
  and counter; `codec(encoding)` looks one up.
- `drivers.session.header.SessionHeader`: a session's metadata records, written once and read once.
- `drivers.errors.first_line(error, limit)`: an error as one line.

Each lives beside the code it belongs to and is imported from there; this module holds what has no other home.
"""

from __future__ import annotations

from enum import StrEnum

__all__ = ["Role"]


class Role(StrEnum):
    """Which side of the rig a camera is; the value keys the session's `devices` record."""

    RS = "rs"
    EVENTS = "events"

    @classmethod
    def _missing_(cls, value: object) -> Role | None:
        # "ev" (the --ev flag's word, the role's value before there was one spelling) still reads, never written.
        return cls.EVENTS if isinstance(value, str) and value.strip().lower() == "ev" else None
