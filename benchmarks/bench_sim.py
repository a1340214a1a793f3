"""Wall time to simulate one second of the default demo rig (target: at most 10 s on 2 cores).

RS 640x360 at 20 fps and a 640x360 event camera, default scene. Frames and events are produced
on two threads, as the recorder runs them (OpenCV and the numba kernels release the GIL).
Prints the wall time, the frame and event counts, and each stream's own time.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.interface import decode_packets  # noqa: E402
from drivers.sim import SceneConfig, SimConfig, SimRig  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=1.0, help="simulated duration")
    parser.add_argument("--scene", default="pan")
    args = parser.parse_args()
    rig = SimRig(SimConfig(scene=SceneConfig(name=args.scene)))
    SimRig(SimConfig()).event_packets(0.01).__next__()  # load the cached kernels outside the timing
    results: dict[str, float] = {}

    def frames() -> None:
        start = time.perf_counter()
        results["frames"] = sum(1 for _ in rig.frames(args.seconds))
        results["frames_s"] = time.perf_counter() - start

    def events() -> None:
        start = time.perf_counter()
        n = n_bytes = 0
        for d in decode_packets(rig.event_packets(args.seconds)):
            n += len(d.cd)
            n_bytes += len(d.packet.data)
        results["events"], results["bytes"] = n, n_bytes
        results["events_s"] = time.perf_counter() - start

    start = time.perf_counter()
    threads = [threading.Thread(target=frames), threading.Thread(target=events)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.perf_counter() - start
    print(f"simulated {args.seconds:.2f} s of scene '{args.scene}' in {wall:.2f} s wall "
          f"({wall / args.seconds:.2f} s per simulated second; target <= 10)")
    print(f"  RS: {results['frames']:.0f} frames 640x360 in {results['frames_s']:.2f} s")
    print(f"  events: {results['events'] / 1e6:.2f} M events ({results['bytes'] / 1e6:.1f} MB EVT3) "
          f"in {results['events_s']:.2f} s, decoded view included")


if __name__ == "__main__":
    main()
