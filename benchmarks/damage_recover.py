"""Issue 22's measurement: `rig recover` and `rig info` on a session damaged in the middle.

    python benchmarks/damage_recover.py [--session s.mcap] [--runs 8] [--bytes 1024] [--seed 0]

Records (or takes) a 1-second simulated session (`rig simulate --duration 1`), then for each run
zeroes `--bytes` at one random place between 10 % and 90 % of the file and runs the installed
commands as a user would: `rig info` on the damaged file (must be one line, exit 1) and
`rig recover` (must exit 0). It prints one Markdown table row per run: where the damage was,
the chunks it touched (from the original's chunk index), the chunks, frames and event packets
kept, and whether every chunk the damage did not touch came back.
"""

from __future__ import annotations

import argparse
import random
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mcap.reader import make_reader  # noqa: E402

from drivers.session.reader import SessionReader  # noqa: E402


def rig(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rig.cli", *args], cwd=ROOT, capture_output=True, text=True)


def counts(path: Path) -> tuple[int, int]:
    with SessionReader(path) as s:
        return sum(1 for _ in s.frames()), sum(1 for _ in s.packets())


def messages_per_chunk(path: Path) -> list[tuple[int, int, list[tuple]]]:
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        topics = {cid: ch.topic for cid, ch in summary.channels.items()}
        out = []
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            f.seek(ci.chunk_start_offset + 9)
            records = breakup_chunk(Chunk.read(ReadDataStream(f)))
            out.append((ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length,
                        [(topics[m.channel_id], m.log_time, m.sequence) for m in records if isinstance(m, Message)]))
        return out


def all_messages(path: Path) -> list[tuple]:
    with open(path, "rb") as f:
        return [(ch.topic, m.log_time, m.sequence)
                for _, ch, m in make_reader(f).iter_messages(log_time_order=False)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--session", type=Path, help="an intact session (default: simulate 1 s)")
    parser.add_argument("--runs", type=int, default=8)
    parser.add_argument("--bytes", type=int, default=1024)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        session = args.session
        if session is None:
            session = tmp / "s.mcap"
            proc = rig("simulate", "--duration", "1", "--out", str(session))
            if proc.returncode:
                sys.exit(proc.stderr)
        data = session.read_bytes()
        chunks = messages_per_chunk(session)
        frames0, packets0 = counts(session)
        print(f"session: {len(data) / 1e6:.1f} MB, {len(chunks)} chunks, {frames0} frames, {packets0} event packets; "
              f"{args.bytes} bytes zeroed at one random place (10-90 %) per run, seed {args.seed}\n")
        print("| run | damaged bytes | chunks touched | chunks kept | frames kept | packets kept | "
              "every untouched chunk kept | `rig info` on damaged file | `rig recover` |")
        print("|---|---|---|---|---|---|---|---|---|")
        rng = random.Random(args.seed)
        worst = 1.0
        for run in range(1, args.runs + 1):
            at = rng.randrange(len(data) // 10, len(data) * 9 // 10)
            end = at + args.bytes
            bad, fixed = tmp / "bad.mcap", tmp / "fixed.mcap"
            bad.write_bytes(data[:at] + bytes(args.bytes) + data[end:])
            info = rig("info", str(bad))
            info_ok = info.returncode == 1 and info.stderr.count("\n") == 1 and "Traceback" not in info.stderr
            fixed.unlink(missing_ok=True)
            rec = rig("recover", str(bad), "--out", str(fixed))
            rec_ok = rec.returncode == 0 and "Traceback" not in rec.stderr
            touched = [c for c in chunks if c[0] < end and c[1] > at]
            untouched = {m for c in chunks if c not in touched for m in c[2]}
            got = set(all_messages(fixed)) if rec_ok else set()
            frames, packets = counts(fixed) if rec_ok else (0, 0)
            worst = min(worst, frames / frames0, packets / packets0)
            kept_chunks = len(chunks) - len(touched) if untouched <= got else "fewer"
            print(f"| {run} | {at}..{end} | {len(touched)} | {kept_chunks} of {len(chunks)} | "
                  f"{frames} of {frames0} | {packets} of {packets0} | {'yes' if untouched <= got else 'NO'} | "
                  f"{'one line, exit 1' if info_ok else 'FAILED: ' + repr(info.stderr[-200:])} | "
                  f"{'exit 0' if rec_ok else 'FAILED: ' + repr(rec.stderr[-200:])} |", flush=True)
        print(f"\nlowest share of frames or packets kept in one run: {worst:.0%}")


if __name__ == "__main__":
    main()
