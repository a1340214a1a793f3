"""Live event camera backend: a Prophesee camera through Metavision HAL (OpenEB's `metavision_hal`).

The raw EVT 3.0 buffers go straight to the recorder, undecoded. Trigger In's main channel is
enabled (the RS camera's ExposureActive arrives there), biases and the Event Rate Controller are
set from the rig config. Without the HAL, `drivers.prophesee_usb` still finds the boards and says
what is missing.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

from drivers.errors import DeviceError
from drivers.interface import Backend, DeviceInfo, EventPacket
from drivers.prophesee_usb import find_prophesee_boards

__all__ = ["PropheseeEventSource"]

HAL_HINT = ("Prophesee's Metavision HAL Python bindings (metavision_hal) are not installed: build and install "
            "OpenEB (github.com/prophesee-ai/openeb, with Python bindings) and its udev rules")


class PropheseeEventSource(Backend):
    """A Prophesee camera (EVK4 / IMX636 and others) streaming raw EVT 3.0.

    Args:
        serial: camera serial (default: the first camera).
        biases: e.g. {"bias_diff_on": 10, "bias_diff_off": 10} (IMX636 offsets).
        erc_rate: Event Rate Controller target in events/s (None leaves it off).
        hal: the metavision_hal module (tests pass a fake with the same API).
    """

    def __init__(self, serial: str | None = None, *, biases: dict[str, int] | None = None,
                 erc_rate: float | None = None, hal=None) -> None:
        if hal is None:
            try:
                import metavision_hal as hal
            except ImportError:
                boards = _usb_summary()
                raise DeviceError(HAL_HINT + (f"; found on USB: {boards}" if boards else "")) from None
        self._hal = hal
        self.serial, self.biases, self.erc_rate = serial, dict(biases or {}), erc_rate
        self._device = self._stream = None
        self.info = DeviceInfo(model="Prophesee", serial=serial or "", width=0, height=0, backend="prophesee")

    def open(self) -> None:
        device = self._hal.DeviceDiscovery.open(self.serial or "")
        if device is None:
            boards = _usb_summary()
            raise DeviceError(f"no Prophesee camera{' with serial ' + self.serial if self.serial else ''} could "
                              f"be opened{'; found on USB: ' + boards if boards else ''}")
        trigger = device.get_i_trigger_in()
        if trigger is None:
            raise DeviceError("this Prophesee camera has no Trigger In: time sync needs it")
        trigger.enable(self._hal.I_TriggerIn.Channel.MAIN)
        if self.biases:
            ll = device.get_i_ll_biases()
            for name, value in self.biases.items():
                if not ll.set(name, int(value)):
                    raise DeviceError(f"Prophesee camera refused bias {name} = {value}")
        if self.erc_rate:
            erc = device.get_i_erc_module()
            if erc is None:
                raise DeviceError("this Prophesee camera has no Event Rate Controller (erc_rate given)")
            erc.enable(True)
            erc.set_cd_event_rate(int(self.erc_rate))
        geometry = device.get_i_geometry()
        hw = device.get_i_hw_identification()
        self._device, self._stream = device, device.get_i_events_stream()
        self.info = DeviceInfo(model=str(hw.get_system_info().get("System Name", "Prophesee")),
                               serial=str(hw.get_serial()), width=int(geometry.get_width()),
                               height=int(geometry.get_height()), backend="prophesee",
                               extra={"biases": str(self.biases), "erc_rate": str(self.erc_rate)})
        super().open()

    def packets(self) -> Iterator[EventPacket]:
        self._start_pass("packets")
        stream = self._stream
        stream.start()
        seq = 0
        try:
            while self._opened:
                ready = stream.wait_next_buffer() if hasattr(stream, "wait_next_buffer") else stream.poll_buffer()
                if ready < 0:
                    break  # the stream ended (camera unplugged or file finished)
                if ready == 0:
                    time.sleep(0.001)
                    continue
                data = stream.get_latest_raw_data()
                if data is None or len(data) == 0:
                    continue
                yield EventPacket(data=bytes(memoryview(data)), seq=seq, width=self.info.width,
                                  height=self.info.height, host_time_ns=time.time_ns())
                seq += 1
        finally:
            stream.stop()

    def close(self) -> None:
        self._device = self._stream = None
        super().close()


def _usb_summary() -> str:
    try:
        boards = find_prophesee_boards()
    except Exception:  # noqa: BLE001 - discovery is a hint here, never the error itself
        return ""
    return "; ".join(f"{b.describe()} ({', '.join(b.problems[:-1]) or 'ok'})" for b in boards)
