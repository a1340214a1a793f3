"""Find Prophesee evaluation kits on USB without the Metavision SDK, and say what stops their use.

USB ids from OpenEB (hal_psee_plugins udev rules and board discovery): EVK4 04b4:00f5, EVK3
04b4:00f4, EVK2 03fd:5832, EVK1 04b4:00f1 or 04b4:00bc. A USB 2 link cannot carry a busy IMX636
scene, so anything below SuperSpeed is flagged (an unknown speed, 0, is reported as unknown, not
flagged); so is a device node the user cannot open (udev).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["PROPHESEE_USB_IDS", "UsbBoard", "find_prophesee_boards"]

PROPHESEE_USB_IDS = {(0x04B4, 0x00F5): "EVK4", (0x04B4, 0x00F4): "EVK3", (0x03FD, 0x5832): "EVK2",
                     (0x04B4, 0x00F1): "EVK1", (0x04B4, 0x00BC): "EVK1"}
# pyusb's usb.util.SPEED_* (libusb_speed): 0 is "unknown" (the OS did not say), not slow.
_SPEEDS = {0: "unknown speed", 1: "low speed (USB 1)", 2: "full speed (USB 1.1)", 3: "high speed (USB 2)",
           4: "SuperSpeed (USB 3)",
           5: "SuperSpeed+ (USB 3.1)"}
UDEV_HINT = ("add OpenEB's udev rules (hal_psee_plugins/resources/rules/88-cyusb.rules and 99-evkv2.rules) to "
             "/etc/udev/rules.d, then `udevadm control --reload-rules && udevadm trigger`")


@dataclass(frozen=True)
class UsbBoard:
    model: str
    vendor_id: int
    product_id: int
    bus: int | None
    address: int | None
    speed: int | None
    accessible: bool

    @property
    def problems(self) -> list[str]:
        out = []
        if self.speed and self.speed < 4:
            out.append(f"linked at {_SPEEDS.get(self.speed, self.speed)}: plug it into a USB 3 port with a USB 3 "
                       "cable, or busy scenes will overflow")
        if not self.accessible:
            out.append(f"no permission to open its device node: {UDEV_HINT}")
        out.append("install OpenEB (Metavision HAL, metavision_hal Python bindings) to stream from it")
        return out

    def describe(self) -> str:
        speed = _SPEEDS.get(self.speed or 0, f"speed code {self.speed}")
        return (f"Prophesee {self.model} {self.vendor_id:04x}:{self.product_id:04x} on bus {self.bus} "
                f"address {self.address}, {speed}")


def _node_accessible(bus: int | None, address: int | None) -> bool:
    if bus is None or address is None:
        return False
    return os.access(f"/dev/bus/usb/{bus:03d}/{address:03d}", os.R_OK | os.W_OK)


def find_prophesee_boards(*, backend=None, accessible: Callable[[int | None, int | None], bool] = _node_accessible
                          ) -> list[UsbBoard]:
    """Prophesee boards on the USB bus, via pyusb (`backend` lets tests pass a fake libusb)."""
    import usb.core

    try:
        devices = list(usb.core.find(find_all=True, backend=backend))
    except usb.core.NoBackendError:
        return []  # no libusb on this machine: nothing can be found (and `rig devices` says so)
    boards = []
    for dev in devices:
        model = PROPHESEE_USB_IDS.get((dev.idVendor, dev.idProduct))
        if model:
            boards.append(UsbBoard(model, dev.idVendor, dev.idProduct, dev.bus, dev.address, dev.speed,
                                   accessible(dev.bus, dev.address)))
    return boards
