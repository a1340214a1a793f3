"""Discovery for `rig devices`: each kind of hardware, what is found, and what is missing to use it."""

from __future__ import annotations

import importlib.util

__all__ = ["list_devices"]


def _lucid(cti: str | None) -> dict:
    devices, missing = [], []
    if importlib.util.find_spec("arena_api") is not None:
        try:
            from arena_api.system import system

            devices += [f"{d.get('model')} serial {d.get('serial')} (Arena)" for d in system.device_infos]
        except Exception as error:  # noqa: BLE001 - a broken SDK install is reported, not raised
            missing.append(f"arena_api is installed but failed: {error}")
    else:
        missing.append("arena_api (LUCID Arena SDK) for --rs lucid")
    from drivers.lucid import find_gentl_producers

    producers = find_gentl_producers(cti)
    if not producers:
        missing.append("a GenTL producer (.cti) via --cti or GENICAM_GENTL64_PATH for --rs genicam")
    elif importlib.util.find_spec("harvesters") is None:
        missing.append("harvesters for --rs genicam: pip install 'hybrid-rig[hardware]'")
    else:
        from harvesters.core import Harvester

        h = Harvester()
        try:
            for p in producers:
                h.add_file(p, check_validity=True)
            h.update()
            devices += [f"{d.model} serial {d.serial_number} (GenTL {producers[0]})" for d in h.device_info_list]
        except Exception as error:  # noqa: BLE001
            missing.append(f"GenTL producer could not be loaded: {error}")
        finally:
            h.reset()
    return {"status": f"{len(devices)} found", "devices": devices, "missing": missing}


def _prophesee() -> dict:
    devices, missing = [], []
    if importlib.util.find_spec("metavision_hal") is None:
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


def list_devices(*, cti: str | None = None) -> dict:
    return {"lucid": _lucid(cti), "prophesee": _prophesee(), "sync_box": _sync_box()}
