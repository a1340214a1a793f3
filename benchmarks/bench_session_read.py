"""Reading a session with every chunk checked (drivers/session/chunks.py) against the mcap library's own
seeking reader (CRCs on, which checks less), on the same file in the same run.

    python benchmarks/bench_session_read.py [--seconds 2] [--repeat 3]

Simulates a session of the demo rig (or takes --session FILE), then decodes its event packets both ways and
prints the seconds of each and their ratio. The checked reader must not cost more than the library's.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from mcap.reader import SeekingReader
from mcap_ros2.decoder import DecoderFactory

from drivers.session import messages
from drivers.session.reader import SessionReader


def _library(path: Path) -> int:
    with open(path, "rb") as f:
        reader = SeekingReader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        return sum(1 for _ in reader.iter_decoded_messages(topics=[messages.EVENTS_TOPIC], log_time_order=False))


def _checked(path: Path) -> int:
    with SessionReader(path) as session:
        return sum(1 for _ in session.packets())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--session", type=Path, help="a session to read (default: simulate one)")
    parser.add_argument("--seconds", type=float, default=2.0, help="simulated seconds (default 2)")
    parser.add_argument("--repeat", type=int, default=3, help="best of this many reads each (default 3)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = args.session
        if path is None:
            from rig.demo import DEMO_RIG
            from rig.simulate import simulate_session

            path = Path(tmp) / "bench.mcap"
            simulate_session(path, DEMO_RIG, args.seconds, truth_per_frame=0)
        times = {}
        for name, read in (("library", _library), ("checked", _checked)):
            best = float("inf")
            for _ in range(args.repeat):
                start = time.perf_counter()
                count = read(path)
                best = min(best, time.perf_counter() - start)
            times[name] = best
            print(f"{name:8s} {best:.3f} s for {count} event packets ({path.stat().st_size / 1e6:.0f} MB)")
        print(f"checked / library: {times['checked'] / times['library']:.2f}")


if __name__ == "__main__":
    main()
