"""`rig devices`: what is connected and usable, and what is missing to use the rest."""

from __future__ import annotations

import argparse
import json


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("devices", help="list connected cameras and sync boxes, and what each needs")
    p.add_argument("--cti", help="a GenTL producer to look through (else GENICAM_GENTL64_PATH)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from rig.devices import list_devices

    found = list_devices(cti=args.cti)
    if args.json:
        print(json.dumps(found, indent=2))
        return 0
    for kind in ("lucid", "prophesee", "sync_box"):
        entry = found[kind]
        print(f"{kind}: {entry['status']}")
        for device in entry["devices"]:
            print(f"  - {device}")
        for need in entry["missing"]:
            print(f"  missing: {need}")
    return 0
