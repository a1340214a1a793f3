"""What `--view` costs the worst-case recording (benchmarks/bench_record.py's rig): the same runs with and without it.

EVT3 at 50 Mev/s plus 2880x1860 Bayer8 frames at 20 fps, fed to the real recorder, in one process:

* as fast as possible (the sources wait for the writer): the real-time factor without and with a live
  view (to an .rrd in a temporary folder, as a headless `--view FILE.rrd`), and their ratio (target ~1.0);
* paced at 1x as live cameras (a full queue drops): the drops per stream without and with the view
  (target 0 both) and the CPU seconds per rig second.

Each repeat runs both, one after the other (alternating which goes first), so both see the same host
load; the view's own line says what it showed and skipped and its thread's CPU time. The last line is
the summary: `summary: fastest off=X.XXx on=Y.YYx ratio=Z.ZZ; paced drops off=F/P on=F/P` (the best
factor of the repeats, the most drops of any).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_record as worst_case  # noqa: E402 - the rig, its fake cameras and the samplers of issue 14's bench

from drivers.session.writer import COMPRESSIONS, SessionWriter  # noqa: E402
from rig.live_view import LiveView  # noqa: E402
from rig.recorder import RecordingStatus, record  # noqa: E402
from rig.viewer_target import viewer_target  # noqa: E402


def run(folder: Path, seconds: float, compression: str, pace: float | None, packets, frames, *, view: bool):
    """(wall s, RecordingResult, peak RSS bytes, CPU s, the LiveView or None) of one recording."""
    mode = f"{'paced' if pace else 'fast'}-{'view' if view else 'plain'}"
    out = folder / f"{mode}.mcap"
    live = LiveView(viewer_target(rrd=folder / f"{mode}.rrd"), name=mode).start() if view else None
    writer = SessionWriter(out, compression=compression)
    with worst_case.PeakRSS() as rss:
        start, cpu = time.perf_counter(), worst_case.cpu_s()
        with (worst_case.FakeRS(bool(pace), seconds, pace, frames) as rs,
              worst_case.FakeEvents(bool(pace), seconds, pace, packets) as ev):
            result = record(writer, rs, ev, view=live.offer if live else None,
                            progress=live.status if live else None)
        wall, cpu = time.perf_counter() - start, worst_case.cpu_s() - cpu
    if live is not None:
        live.close(RecordingStatus(elapsed_s=result.wall_s, frames=result.frames.items,
                                   events=result.events.events,
                                   drops=(result.frames.dropped, result.events.dropped)))
        (folder / f"{mode}.rrd").unlink()
    out.unlink()
    return wall, result, rss.peak, cpu, live


def describe(label: str, seconds: float, wall: float, result, peak: int, cpu: float, live) -> str:
    f, e = result.frames, result.events
    line = (f"  {label:9s}: {seconds / wall:.2f}x real time ({wall:.2f} s for {seconds:g} s), drops frames "
            f"{f.dropped} packets {e.dropped}, queue high-water frames {f.queue_high_water}/{f.queue_capacity} "
            f"packets {e.queue_high_water}/{e.queue_capacity}, CPU {cpu / seconds:.2f} s per rig s, "
            f"peak RSS {peak / 1e6:.0f} MB")
    if live is not None:
        line += (f"\n             view showed {live.shown['frames']} frames, {live.shown['events']} event images, "
                 f"{live.shown['status']} statuses; skipped {live.dropped}; view thread CPU {live.thread_cpu_s:.2f} s"
                 + (f"; {live.error}" if live.error else ""))
    return line


def _drops(drops: tuple[int, int] | None) -> str:
    return "n/a" if drops is None else f"{drops[0]}/{drops[1]}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="seconds of rig data per run (default 10)")
    parser.add_argument("--compression", default="zstd", choices=COMPRESSIONS, help="chunk compression (default zstd)")
    parser.add_argument("--repeat", type=int, default=1, help="pairs of runs (without, with the view) per mode")
    parser.add_argument("--dir", type=Path, help="where the files go (default: a temporary folder)")
    parser.add_argument("--no-paced", action="store_true", help="skip the paced runs")
    args = parser.parse_args()
    packets = worst_case.synthetic_packets(args.seconds)[: int(args.seconds * worst_case.PACKETS_PER_S)]
    frames = worst_case.synthetic_frames()
    mb_s = (sum(len(p) for p in packets[:worst_case.PACKETS_PER_S]) + frames[0].nbytes * worst_case.FPS) / 1e6
    print(f"rig data rate: {mb_s:.0f} MB/s; {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; "
          f"{args.seconds:g} s per run, {args.compression}")
    best = {False: 0.0, True: 0.0}
    paced_drops: dict[bool, tuple[int, int] | None] = {False: None, True: None}
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        folder = Path(tmp)
        for pace in [None] if args.no_paced else [None, 1.0]:
            print("as fast as possible:" if pace is None else "paced at 1x as live cameras:")
            for k in range(args.repeat):
                for view in (False, True) if k % 2 == 0 else (True, False):  # neither always goes first
                    wall, result, peak, cpu, live = run(folder, args.seconds, args.compression, pace, packets,
                                                        frames, view=view)
                    print(describe("view on" if view else "view off", args.seconds, wall, result, peak, cpu, live))
                    if pace is None:
                        best[view] = max(best[view], args.seconds / wall)
                    else:
                        drops = (result.frames.dropped, result.events.dropped)
                        paced_drops[view] = max(paced_drops[view] or drops, drops, key=sum)
    print(f"summary: fastest off={best[False]:.2f}x on={best[True]:.2f}x ratio={best[True] / best[False]:.2f}; "
          f"paced drops off={_drops(paced_drops[False])} on={_drops(paced_drops[True])}")


if __name__ == "__main__":
    main()
