"""Camera backends, event codecs, the simulator and replay: everything that produces data.

Public codec API: `read_events`, `iter_events`, `write_raw`, the event dtypes, and the
stream-level `StreamDecoder` / `StreamEncoder` used on packets.
"""

from drivers.event_files import iter_events as iter_events
from drivers.event_files import read_events as read_events
from drivers.event_files import read_raw_header as read_raw_header
from drivers.event_files import write_raw as write_raw
from drivers.events import EVENT_DTYPE as EVENT_DTYPE
from drivers.events import TRIGGER_DTYPE as TRIGGER_DTYPE
from drivers.events import EventData as EventData
from drivers.stream_decoder import StreamDecoder as StreamDecoder
from drivers.stream_encoder import StreamEncoder as StreamEncoder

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
