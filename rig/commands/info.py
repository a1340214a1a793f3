"""`rig info FILE`: describe an event file (.raw, .dat) or a session (.mcap)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from drivers.errors import RigError

_EVENT_SUFFIXES = {".raw", ".dat"}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="describe an event file (.raw, .dat) or a session (.mcap)")
    p.add_argument("file", help="Prophesee RAW (EVT 2.0/2.1/3.0), DAT, or session MCAP")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    path = Path(args.file)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    if path.suffix.lower() == ".mcap" or _is_mcap(path):
        from drivers.errors import SessionInProgressError
        from rig.session_info import summarize_in_progress, summarize_session

        try:
            summary = summarize_session(path)
        except SessionInProgressError:
            summary = summarize_in_progress(path)
            print(json.dumps(summary, indent=2) if args.json else format_in_progress(summary))
            return 0
        print(json.dumps(summary, indent=2) if args.json else format_session(summary))
        return 0
    from drivers.raw_header import is_event_file

    if path.suffix.lower() not in _EVENT_SUFFIXES and not is_event_file(path):  # a RAW by another name passes
        raise RigError(f"{path}: not a RAW, DAT or MCAP file (it has neither `% ` header lines nor MCAP's "
                       "magic bytes); rig info reads Prophesee RAW/DAT event files and sessions (.mcap)")
    from drivers.event_summary import summarize_event_file

    summary = summarize_event_file(path)
    print(json.dumps(summary, indent=2) if args.json else format_events(summary))
    return 0


def _is_mcap(path: Path) -> bool:
    from drivers.session import messages

    with open(path, "rb") as f:
        return f.read(8) == messages.MCAP_MAGIC


def format_events(s: dict) -> str:
    lines = [
        f"file        {s['file']}",
        f"encoding    {s['encoding']}",
        f"geometry    {s['width']}x{s['height']}",
        f"events      {s['events']} (ON {s['on']}, OFF {s['off']})",
    ]
    if s["t_min"] is not None:
        rate = f"{s['rate_ev_per_s'] / 1e6:.3f} Mev/s" if s["rate_ev_per_s"] else "n/a"
        lines.append(f"time        {s['t_min']} .. {s['t_max']} us ({s['duration_s']:.6f} s), mean rate {rate}")
    lines.append(f"triggers    {s['triggers']}")
    for channel, edges in s["triggers_by_channel"].items():
        lines.append(f"  channel {channel}: {edges['rising']} rising, {edges['falling']} falling")
    if s["dropped_outside_geometry"]:
        lines.append(f"dropped     {s['dropped_outside_geometry']} events outside the geometry")
    if s["trailing_bytes"]:
        lines.append(f"truncated   {s['trailing_bytes']} trailing bytes ignored")
    return "\n".join(lines)


def _chunks_line(c: dict | None) -> str:
    """Whether every chunk could be checked: a chunk without a CRC may hold altered bytes unseen."""
    if not c:
        return "chunks      not checked"
    if c.get("unindexed"):
        return "chunks      NOT CHECKABLE: the file has no chunk index to check what was read against"
    if c["unchecked"]:
        return (f"chunks      {c['chunks']} read; {c['unchecked']} carry no CRC (NOT CHECKABLE: damage inside them "
                "cannot be detected)")
    return f"chunks      {c['chunks']}, every one matches its CRC and its index"


def format_in_progress(s: dict) -> str:
    lines = [f"file        {s['file']}",
             "recording   IN PROGRESS: no index until it ends; so far, in its "
             f"{s['chunks']} complete chunks ({s['bytes'] / 1e6:.1f} MB written):",
             f"duration    {s['duration_s']:.3f} s"]
    lines += [f"  {topic:18s} {n} messages" for topic, n in s["topics"].items()]
    return "\n".join(lines)


def format_session(s: dict) -> str:
    lines = [f"file        {s['file']}", f"duration    {s['duration_s']:.3f} s"]
    for topic, n in sorted(s["topics"].items()):
        lines.append(f"  {topic:18s} {n} messages")
    if s["frames"]:
        w, h, fmt = s["frame_size"]
        lines.append(f"frames      {s['frames']} x {w}x{h} {fmt}, {s['frame_rate_hz'] or 0:.2f} fps")
    if s["event_packets"]:
        gw, gh = s["event_geometry"]
        rate = (s["event_rate_ev_per_s"] or 0) / 1e6
        lines.append(f"events      {s['events']} in {s['event_packets']} packets, {gw}x{gh}, {rate:.2f} Mev/s, "
                     f"{s['triggers']} trigger edges")
    if s.get("correction"):
        c = s["correction"]
        lines.append(f"output of   rig correct: {c.get('session')} with {c.get('model')} ({c.get('calibration')})")
    elif s["drops"] is not None and None in s["drops"].values():  # imported: the other tool kept no count
        lines.append("drops       unknown: not recorded by rig record (imported)")
    elif s["drops"] is not None:
        lines.append(f"drops       frames {s['drops']['frames']}, event packets {s['drops']['event_packets']}")
    else:
        lines.append("drops       unknown: the recording did not finish (no 'recording' record)")
    if s.get("recovered"):
        lines += _recovered_lines(s["recovered"])
    for name, gaps in (s["gaps"] or {}).items():
        for gap in gaps:
            lines.append(f"gap         {name}: {gap['seconds']:.1f} s")
    for role, dev in s["devices"].items():
        lines.append(f"device      {role}: {dev.get('model')} {dev.get('serial')} ({dev.get('backend')})")
    lines.append(_chunks_line(s.get("chunks")))
    lines.append(f"calibration {'present' if s['calibration'] else 'none'}")
    lines.append(f"truth       {'present (simulated session)' if s['truth'] else 'none'}")
    return "\n".join(lines)


def _recovered_lines(r: dict) -> list[str]:
    """What `rig recover` could not read, as it wrote it into the session's `recording` record."""
    unchecked = r.get("unchecked_chunks") or 0
    caveat = (f"; {unchecked} of its chunks carried no CRC: damage inside them could not be detected"
              if unchecked else "")
    if r.get("complete"):
        return [f"recovered   from {r.get('source')}: nothing found lost{caveat}"]
    lost = r.get("lost")
    lost_text = ", ".join(f"{topic} {n}" for topic, n in sorted(lost.items())) if lost else "unknown"
    damage = r.get("damage") or []
    lines = [f"INCOMPLETE  recovered from {r.get('source')}: {len(damage)} damaged ranges, "
             f"{r.get('chunks_skipped', 0)} chunks skipped ({r.get('bytes_lost', 0)} bytes); lost {lost_text}{caveat}"]
    start = r.get("start_ns")
    for d in damage:
        where = f"bytes {d['bytes'][0]}..{d['bytes'][1]}"
        if d.get("time_ns") and start is not None:
            t0, t1 = ((t - start) / 1e9 for t in d["time_ns"])
            where += f", {t0:.3f}..{t1:.3f} s" if d.get("chunks") else f", after {t0:.3f} s"
        held = ", ".join(f"{topic} {n}" for topic, n in sorted((d.get("lost") or {}).items()))
        lines.append(f"  damaged   {where}: {d.get('reason')}{'; held ' + held if held else ''}")
    for record in r.get("lost_records") or []:
        lines.append(f"  lost      {record}")
    return lines
