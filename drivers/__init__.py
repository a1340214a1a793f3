"""Camera backends, event codecs, the simulator and replay: everything that produces data.

Public codec API: `read_events`, `iter_events`, `write_raw`, the event dtypes, and the
stream-level `StreamDecoder` / `StreamEncoder` used on packets.
"""

from drivers.lazy import lazy_exports

# Imported on first use (drivers.lazy): importing the package stays cheap.
_EXPORTS = {
    "iter_events": "drivers.event_files",
    "read_events": "drivers.event_files",
    "read_raw_header": "drivers.event_files",
    "write_raw": "drivers.event_files",
    "EVENT_DTYPE": "drivers.events",
    "TRIGGER_DTYPE": "drivers.events",
    "EventData": "drivers.events",
    "StreamDecoder": "drivers.stream_decoder",
    "StreamEncoder": "drivers.stream_encoder",
}

__all__ = [
    "EVENT_DTYPE",
    "TRIGGER_DTYPE",
    "EventData",
    "StreamDecoder",
    "StreamEncoder",
    "iter_events",
    "read_events",
    "read_raw_header",
    "write_raw",
]

__getattr__ = lazy_exports(__name__, _EXPORTS)
