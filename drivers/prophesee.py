"""Live event camera backend: a Prophesee camera through Metavision HAL (OpenEB's `metavision_hal`).

The raw buffers go straight to the recorder, undecoded, labelled with the encoding the camera
reports. Trigger In's main channel is enabled (the RS camera's ExposureActive arrives there);
biases and the Event Rate Controller are set from the rig config, each checked against the range
the HAL publishes. Without the HAL, `drivers.prophesee_usb` still finds the boards and says what
is missing.

Raw bytes across OpenEB versions (read from the bindings' sources, `hal/python/bindings/
i_events_stream_python.cpp` at each tag): up to 4.4 `get_latest_raw_data()` returns a numpy
array (read directly); 4.5-4.6 return a `RawDataBuffer` (a bound std::vector without the buffer
protocol) and 5.x a `RawBuffer` exposing only `size()`. The one supported way to the bytes in every
version is `log_raw_data(path)`: each buffer taken is appended to that RAW file as it is taken, so
`RawTap` reads the file's new bytes after each buffer (starting a new file every 0.2 s, which
bounds disk use and the delay of the HAL's file buffer; what it holds when a recording stops
comes out when the stream stops).
`wait_next_buffer()` holds the GIL while it blocks, so the stream is polled (`poll_buffer()` and a
short sleep), as OpenEB's own samples do: other threads run and `close()` ends the loop.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
import traceback
from collections.abc import Iterator
from dataclasses import dataclass, field

from drivers.errors import DeviceError, first_line
from drivers.interface import Backend, DeviceInfo, EventEncoding, EventPacket
from drivers.prophesee_usb import find_prophesee_boards

__all__ = ["PropheseeEventSource", "PropheseeOptions", "RawTap", "open_prophesee_source"]

HAL_HINT = ("Prophesee's Metavision HAL Python bindings (metavision_hal) are not installed: build and install "
            "OpenEB (github.com/prophesee-ai/openeb, with Python bindings) and its udev rules")
POLL_SLEEP_S = 0.002
# A new log file past either limit: disk use stays bounded, and bytes the HAL's file buffer
# holds back (up to 8 KiB, seconds of a quiet scene) come out within ROTATE_S.
ROTATE_BYTES = 64 << 20
ROTATE_S = 0.2
_HEADER_END = b"% end\n"


@dataclass(frozen=True)
class PropheseeOptions:
    """rig.toml [prophesee]."""

    biases: dict[str, int] = field(default_factory=dict)
    erc_rate: float | None = None

    def __post_init__(self) -> None:
        if self.erc_rate is not None and not self.erc_rate > 0:
            raise ValueError("erc_rate must be positive (events per second)")


class RawTap:
    """The bytes of each buffer taken from an I_EventsStream, whatever the OpenEB version.

    The log is started before streaming; the first buffer decides: one with the buffer protocol
    (OpenEB <= 4.4's numpy array) is read directly and the log stopped; otherwise the log's new
    bytes are the data. The log's RAW header is skipped.
    """

    def __init__(self, stream) -> None:
        self._stream = stream
        self._dir = tempfile.mkdtemp(prefix="rig-prophesee-")
        self._direct: bool | None = None
        self._file = None
        self._count = 0
        self._finished = False
        self._start_log()

    def _start_log(self) -> None:
        path = os.path.join(self._dir, f"stream-{self._count}.raw")
        self._count += 1
        if not self._stream.log_raw_data(path):
            raise DeviceError(f"Prophesee camera: cannot log its raw stream to {path}")
        self._path, self._file, self._header_done, self._pending = path, None, False, b""
        self._log_started = time.monotonic()

    def _read_log(self) -> bytes:
        if self._file is None:
            try:
                self._file = open(self._path, "rb")  # noqa: SIM115 - kept open across reads, closed in _end_log
            except FileNotFoundError:
                return b""  # nothing flushed yet
        data = self._file.read()
        if self._header_done:
            return data
        self._pending += data
        return self._skip_header()

    def _skip_header(self) -> bytes:
        """OpenEB writes its RAW header (GenericHeader::to_string) ending in '% end'; the data follows it.

        Only that line ends the header: a data byte may be '%' too.
        """
        buf = self._pending
        if not buf:
            return b""  # nothing flushed yet
        if not buf.startswith(b"%"):  # no header at all: all of it is data
            self._header_done, self._pending = True, b""
            return buf
        end = buf.find(_HEADER_END)
        if end < 0:
            return b""  # the header is not all there yet
        self._header_done, self._pending = True, b""
        return buf[end + len(_HEADER_END):]

    def _end_log(self) -> bytes:
        self._stream.stop_log_raw_data()  # flushes and closes the HAL's file
        rest = self._read_log()
        if self._file is not None:
            self._file.close()
            self._file = None
        if os.path.exists(self._path):
            os.unlink(self._path)
        return rest

    def take(self, buffer) -> bytes:
        """The bytes of a buffer just returned by get_latest_raw_data() (b"" when none yet)."""
        if self._direct is None and buffer is not None and _buffer_size(buffer) > 0:
            try:
                memoryview(buffer)
                self._direct = True
            except TypeError:
                self._direct = False
            if self._direct:
                self._end_log()
        if self._direct:
            return bytes(memoryview(buffer)) if buffer is not None else b""
        data = self._read_log()
        if self._file is not None and (self._file.tell() > ROTATE_BYTES
                                       or time.monotonic() - self._log_started > ROTATE_S):
            data += self._end_log()
            self._start_log()
        return data

    def finish(self) -> bytes:
        """The bytes still in the log (the HAL's file buffer); removes the temporary files. Idempotent."""
        if self._finished:
            return b""
        self._finished = True
        try:
            return b"" if self._direct else self._end_log()
        finally:
            shutil.rmtree(self._dir, ignore_errors=True)


def _buffer_size(buffer) -> int:
    size = getattr(buffer, "size", None)
    if callable(size):  # OpenEB 5.x RawBuffer: size() only
        return int(size())
    if size is not None:  # numpy
        return int(size)
    return len(buffer)  # OpenEB 4.5-4.6 RawDataBuffer (a bound vector)


class PropheseeEventSource(Backend):
    """A Prophesee camera (EVK4 / IMX636 and others) streaming its raw event format.

    Args:
        serial: camera serial (default: the first camera).
        options: the rig.toml [prophesee] settings.
        hal: the metavision_hal module (default: imported; tests pass a fake of one OpenEB version).
    """

    def __init__(self, serial: str | None = None, options: PropheseeOptions | None = None, *, hal=None) -> None:
        if hal is None:
            try:
                import metavision_hal as hal
            except ImportError:
                boards = _usb_summary()
                raise DeviceError(HAL_HINT + (f"; found on USB: {boards}" if boards else "")) from None
        self._hal = hal
        self.serial, self.options = serial, options or PropheseeOptions()
        self._device = self._stream = None
        self.info = DeviceInfo(model="Prophesee", serial=serial or "", width=0, height=0, backend="prophesee",
                               live=True)

    def open(self) -> None:
        """Open the camera and set it up; on any failure the device is released before the error is raised."""
        device = self._open_device()
        try:
            self.info, self._stream = self._set_up(device)
        except BaseException as error:
            # The HAL frees a device when no Python object refers to it, and the error's traceback
            # holds the set-up's locals (the device and its facilities): clear them, drop ours.
            traceback.clear_frames(error.__traceback__)
            del device
            if isinstance(error, RuntimeError):  # a HalException the set-up did not expect
                raise DeviceError(f"Prophesee camera set-up failed: {first_line(error)}") from None
            raise
        self._device = device
        super().open()

    def _open_device(self):  # noqa: ANN202 - a metavision_hal.Device
        try:
            device = self._hal.DeviceDiscovery.open(self.serial or "")
        except RuntimeError as error:  # the HAL raises when a camera is there but cannot be opened (busy)
            raise DeviceError(f"Prophesee camera could not be opened: {first_line(error)}") from None
        if device is None:
            boards = _usb_summary()
            raise DeviceError(f"no Prophesee camera{' with serial ' + self.serial if self.serial else ''} could "
                              f"be opened{'; found on USB: ' + boards if boards else ''}")
        return device

    def _set_up(self, device) -> tuple[DeviceInfo, object]:
        """Trigger In, biases and ERC set on an open device; its DeviceInfo and events stream."""
        trigger = device.get_i_trigger_in()
        if trigger is None:
            raise DeviceError("this Prophesee camera has no Trigger In: time sync needs it")
        if trigger.enable(self._hal.I_TriggerIn.Channel.MAIN) is False:
            raise DeviceError("Prophesee camera refused to enable Trigger In's main channel")
        extra = {"biases": str(_set_biases(device, self.options.biases))}
        if self.options.erc_rate:
            extra["erc_rate"] = str(_set_erc(device, int(self.options.erc_rate)))
        geometry = device.get_i_geometry()
        hw = device.get_i_hw_identification()
        info = DeviceInfo(model=_model_name(hw), serial=str(hw.get_serial()), width=int(geometry.get_width()),
                          height=int(geometry.get_height()), backend="prophesee", live=True,
                          encoding=_stream_encoding(hw), extra={**extra, **_system_info(hw)})
        return info, device.get_i_events_stream()

    def packets(self) -> Iterator[EventPacket]:
        self._start_pass("packets")
        stream = self._stream
        tap = RawTap(stream)
        stream.start()
        seq = 0
        try:
            while self._opened:
                ready = stream.poll_buffer()
                if ready < 0:
                    break  # the stream ended (camera unplugged)
                if ready == 0:
                    time.sleep(POLL_SLEEP_S)
                    continue
                data = tap.take(stream.get_latest_raw_data())
                if data:
                    yield self._packet(data, seq)
                    seq += 1
        finally:
            stream.stop()
            rest = tap.finish()
        if rest:  # what the HAL's log still held when the stream stopped
            yield self._packet(rest, seq)

    def _packet(self, data: bytes, seq: int) -> EventPacket:
        return EventPacket(data=data, seq=seq, width=self.info.width, height=self.info.height,
                           host_time_ns=time.time_ns(), encoding=self.info.encoding)

    def close(self) -> None:
        super().close()  # first: a packets() loop polling in another thread sees it and ends
        self._device = self._stream = None


def _set_biases(device, biases: dict[str, int]) -> dict[str, int]:
    """Each bias checked by name and range before it is set; the values read back."""
    if not biases:
        return {}
    ll = device.get_i_ll_biases()
    if ll is None:
        raise DeviceError("this Prophesee camera has no bias control (biases given)")
    known = dict(ll.get_all_biases())
    applied = {}
    for name, value in biases.items():
        if name not in known:
            raise DeviceError(f"Prophesee camera has no bias {name!r}; it has: {', '.join(sorted(known))}")
        lo, hi = ll.get_bias_info(name).get_bias_range()
        if not lo <= int(value) <= hi:
            raise DeviceError(f"Prophesee bias {name} = {value} is outside its range {lo}..{hi}")
        try:
            ok = ll.set(name, int(value))
        except RuntimeError as error:  # unknown, read-only or out-of-range bias (HalException)
            raise DeviceError(f"Prophesee bias {name} = {value} refused ({lo}..{hi}): {first_line(error)}") from None
        if ok is False:
            raise DeviceError(f"Prophesee bias {name} = {value} refused ({lo}..{hi})")
        applied[name] = int(ll.get(name))
    return applied


def _set_erc(device, rate: int) -> int:
    """The Event Rate Controller on at `rate` events/s, checked against its range; the rate read back."""
    erc = device.get_i_erc_module()
    if erc is None:
        raise DeviceError("this Prophesee camera has no Event Rate Controller (erc_rate given)")
    lo, hi = int(erc.get_min_supported_cd_event_rate()), int(erc.get_max_supported_cd_event_rate())
    if not lo <= rate <= hi:
        raise DeviceError(f"Prophesee erc_rate = {rate} is outside the camera's range {lo}..{hi} events/s")
    try:
        erc.enable(True)
        erc.set_cd_event_rate(rate)
    except RuntimeError as error:
        raise DeviceError(f"Prophesee erc_rate = {rate} refused ({lo}..{hi}): {first_line(error)}") from None
    return int(erc.get_cd_event_rate())


def _stream_encoding(hw) -> EventEncoding:
    """The format the camera streams in (e.g. 'EVT3', or 'EVT21;height=720;width=1280')."""
    text = str(hw.get_current_data_encoding_format())
    try:
        return EventEncoding.parse(text.split(";")[0])
    except ValueError:
        raise DeviceError(f"Prophesee camera streams {text!r}; supported: evt2, evt21, evt3") from None


def _model_name(hw) -> str:
    """Integrator and sensor from HAL identification, e.g. 'Prophesee IMX636'."""
    sensor = getattr(hw.get_sensor_info(), "name", "")
    integrator = hw.get_integrator() if hasattr(hw, "get_integrator") else ""
    return " ".join(str(part) for part in (integrator, sensor) if part) or "Prophesee"


def _system_info(hw) -> dict[str, str]:
    try:
        return {f"hal {k}": str(v) for k, v in dict(hw.get_system_info()).items()}
    except RuntimeError:
        return {}


def _usb_summary() -> str:
    try:
        boards = find_prophesee_boards()
    except Exception:  # noqa: BLE001 - discovery is a hint here, never the error itself
        return ""
    return "; ".join(f"{b.describe()} ({', '.join(b.problems[:-1]) or 'ok'})" for b in boards)



def open_prophesee_source(arg: str | None, role: str, options: PropheseeOptions, context) -> PropheseeEventSource:
    """The registry's `prophesee[:SERIAL]` backend (`drivers.backends`)."""
    return PropheseeEventSource(arg, options)
