"""Discovery for `rig devices`: each kind of hardware, what is found, and what is missing to use it.

Every probe runs in its own daemon thread with a deadline: an SDK that blocks on a silent camera
(a GigE discovery that never returns, a HAL stuck opening a board) is reported as not answering
instead of hanging the command.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

__all__ = ["PROBE_TIMEOUT_S", "list_devices"]

PROBE_TIMEOUT_S = 8.0


def _lucid(cti: str | None) -> dict:
    devices, missing = [], []
    try:
        from arena_api.system import system
    except ImportError:
        missing.append("arena_api (LUCID Arena SDK) for --rs lucid")
    else:
        try:
            devices += [f"{d.get('model')} serial {d.get('serial')} (Arena)" for d in system.device_infos]
        except Exception as error:  # noqa: BLE001 - a broken SDK install is reported, not raised
            missing.append(f"arena_api is installed but failed: {error}")
    from drivers.errors import DeviceError
    from drivers.genicam import find_gentl_producers, gentl_devices

    producers = find_gentl_producers(cti)
    if not producers:
        missing.append("a GenTL producer (.cti) via --cti or GENICAM_GENTL64_PATH for --rs genicam")
    else:
        try:
            devices += gentl_devices(producers)
        except DeviceError as error:
            missing.append(str(error))
    return {"status": f"{len(devices)} found", "devices": devices, "missing": missing}


def _prophesee() -> dict:
    devices, missing = [], []
    try:
        import metavision_hal  # noqa: F401 - only whether it imports
    except ImportError:
        missing.append("metavision_hal (OpenEB) to stream: build OpenEB with Python bindings")
    try:
        from drivers.prophesee_usb import find_prophesee_boards

        for board in find_prophesee_boards():
            devices.append(board.describe())
            missing += [p for p in board.problems if "OpenEB" not in p]
    except Exception as error:  # noqa: BLE001 - no libusb is a finding, not a failure
        missing.append(f"USB discovery unavailable ({error}): install libusb-1.0")
    return {"status": f"{len(devices)} found", "devices": devices, "missing": missing}


def _sync_box() -> dict:
    try:
        from drivers.syncbox import find_sync_boxes

        boxes = find_sync_boxes()
    except Exception as error:  # noqa: BLE001
        return {"status": "unknown", "devices": [], "missing": [str(error)]}
    return {"status": f"{len(boxes)} found", "devices": [f"MCP2221A at {b.get('path')}" for b in boxes],
            "missing": []}


def _bounded(probes: dict[str, Callable[[], dict]], timeout_s: float) -> dict:
    """Run the probes side by side; one that has not returned by the deadline is reported as silent."""
    results: dict[str, dict] = {}

    def run(kind: str, probe: Callable[[], dict]) -> None:
        try:
            results[kind] = probe()
        except Exception as error:  # noqa: BLE001 - a probe's failure is a finding
            results[kind] = {"status": "unknown", "devices": [], "missing": [f"{type(error).__name__}: {error}"]}

    threads = {kind: threading.Thread(target=run, args=(kind, probe), name=f"rig-devices-{kind}", daemon=True)
               for kind, probe in probes.items()}
    for t in threads.values():
        t.start()
    deadline = time.monotonic() + timeout_s  # one deadline for all: the probes run together
    for t in threads.values():
        t.join(max(0.0, deadline - time.monotonic()))
    return {kind: results.get(kind) or {
        "status": "no answer", "devices": [],
        "missing": [f"discovery did not answer within {timeout_s:g} s: an SDK is blocked on a device "
                    "(unplug and replug it, or check its power and network link)"]} for kind in probes}


def list_devices(*, cti: str | None = None, timeout_s: float = PROBE_TIMEOUT_S) -> dict:
    return _bounded({"lucid": lambda: _lucid(cti), "prophesee": _prophesee, "sync_box": _sync_box}, timeout_s)
