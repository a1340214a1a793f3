"""What a session says about itself: its metadata records as one value, written once and read once.

The records (MCAP metadata: each key's value stored as JSON text), with the names and keys they have
always had on disk:

- `rig`: how the session was made. `kind` is "recorded", "simulated" or "imported"; recordings name
  their backends (`rs_backend`, `ev_backend`) and simulated ones their `config`; imports say where
  the data came from (`events_from`, `frames_from`) and what their log times are (`clocks`).
- `devices`: per `Role` ("rs", "events"): model, serial, firmware, width, height, backend, live,
  the event stream's encoding, and the backend's extras.
- `software`: the writer's version and creation time (`SessionWriter` writes it itself).
- `recording`: what the data's writer delivered (the recorder's `RecordingResult`, an import's
  counts), and what `rig recover` could not read (`recovered`).
- `truth`: simulated sessions only: the rig's ground truth, its `sim_config`, `truth_per_frame`.
- `correction`: the provenance of a session written by `rig correct`.

A writer builds one header before the first message and `write`s it; the `recording` record is
known only after the last one, so whoever wrote the messages writes `SessionHeader(recording=...)`
then. Reading tolerates any record or key missing (older sessions, salvaged ones).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from drivers.vocabulary import Role

if TYPE_CHECKING:
    from drivers.interface import DeviceInfo

__all__ = ["RECORDS", "SessionHeader", "device_record"]


@dataclass(frozen=True)
class SessionHeader:
    """A session's metadata records; an empty (or None) record is one the session does not have."""

    rig: dict = field(default_factory=dict)
    devices: dict[Role | str, dict] = field(default_factory=dict)
    software: dict = field(default_factory=dict)
    recording: dict = field(default_factory=dict)
    truth: dict | None = None
    correction: dict | None = None

    # --- writing ------------------------------------------------------------------------------
    @classmethod
    def of_sources(cls, rig: dict, frames: object = None, events: object = None,
                   truth: dict | None = None) -> SessionHeader:
        """The header of a recording from opened sources (anything with a `DeviceInfo` as `.info`)."""
        devices = {role: device_record(source.info) for role, source in ((Role.RS, frames), (Role.EVENTS, events))
                   if source is not None}
        return cls(rig=rig, devices=devices, truth=truth)

    def to_records(self) -> dict[str, dict]:
        """Record name -> values, for `SessionWriter.add_metadata`: every record this header has."""
        out = {}
        for f in dataclasses.fields(self):
            values = getattr(self, f.name)
            if values or (values is not None and f.default is None):  # truth: {} is a record; rig: {} is none
                out[f.name] = {str(k): v for k, v in values.items()}
        return out

    def write(self, writer) -> None:
        """Add every record this header has to a `SessionWriter`."""
        for name, values in self.to_records().items():
            writer.add_metadata(name, values)

    # --- reading ------------------------------------------------------------------------------
    @classmethod
    def from_metadata(cls, metadata: Mapping[str, Mapping]) -> SessionHeader:
        """From `SessionReader.metadata()`; a missing record, or one that is not a table, reads as absent."""
        records = {f.name: _table(metadata.get(f.name)) for f in dataclasses.fields(cls)}
        devices = {_role_or_key(k): dict(v) for k, v in (records["devices"] or {}).items() if isinstance(v, Mapping)}
        return cls(rig=records["rig"] or {}, devices=devices, software=records["software"] or {},
                   recording=records["recording"] or {}, truth=records["truth"], correction=records["correction"])

    @classmethod
    def read(cls, reader) -> SessionHeader:
        """The header of an open `SessionReader`."""
        return cls.from_metadata(reader.metadata())

    @property
    def kind(self) -> str | None:
        """"recorded", "simulated", "imported"; None where the session does not say."""
        kind = self.rig.get("kind")
        return kind if isinstance(kind, str) else None

    @property
    def host_clock(self) -> bool:
        """Whether log times are one host clock for every topic (an import's are the sensors' own times)."""
        return self.kind != "imported"

    def device(self, role: Role | str) -> dict:
        """The `devices` entry of one role ({} where there is none)."""
        return self.devices.get(Role(role), {})

    @property
    def sim_config(self) -> dict | None:
        """The simulated rig's configuration (`SimConfig.to_dict`) of a simulated session; None for others."""
        config = (self.truth or {}).get("sim_config")
        return config if isinstance(config, dict) else None

    @property
    def software_version(self) -> str | None:
        return self.software.get("version")

    @property
    def recovered(self) -> dict:
        """What `rig recover` wrote about this session's damage ({} where it was not recovered)."""
        recovered = self.recording.get("recovered")
        return recovered if isinstance(recovered, dict) else {}

    @property
    def finished(self) -> bool:
        """Whether the recorder (or importer) wrote its `recording` record: the recording ended."""
        return bool(set(self.recording) - {"recovered"})


RECORDS = tuple(f.name for f in dataclasses.fields(SessionHeader))  # the metadata records a header holds


def device_record(info: DeviceInfo) -> dict:
    """A backend's `DeviceInfo` as the `devices` record stores it."""
    return {"model": info.model, "serial": info.serial, "firmware": info.firmware, "width": info.width,
            "height": info.height, "backend": info.backend, "live": info.live,
            **({"encoding": info.encoding.value} if info.encoding else {}), **info.extra}


def _table(value: object) -> dict | None:
    return dict(value) if isinstance(value, Mapping) else None


def _role_or_key(key: str) -> Role | str:
    # An entry under a name that is no role (a future one) is kept, not dropped.
    try:
        return Role(key)
    except ValueError:
        return key
