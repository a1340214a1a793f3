"""What one shard costs at the start and at the end of a long session: the seek, not the walk.

    .venv/bin/python benchmarks/bench_shards.py [--seconds 60] [--base-seconds 2] [--work DIR]

Builds a long session cheaply: it simulates `--base-seconds` of the demo rig once, then writes
its frames and event packets again and again with shifted times until `--seconds` (frames: ids
and both clocks moved; events: every EVT 3.0 TIME_HIGH word moved by whole 4096 us steps, so the
stream stays one continuous stream with its counter's wraps). It writes that session twice: as
`SessionWriter` writes now (seekable), and as sessions were written before the per-packet time
base and the frame lane (`seekable=False`, read from the start). Then it times
`rig correct SESSION --frames K:K+1 --times 1` in a fresh process on the first and the last frame
of each, and the model's own time on that frame in this process.

The last line is `summary: first_s=A last_s=B ratio=R overhead_s=O` for the seekable session:
A and B are the command's wall times on the first and last frame, R = B / A, and O the larger
of the two minus the model's own time (process start, imports, model load, planning, the clock
re-sync, the seek and the outputs). The model's own time is its first call in a fresh process, as
the command pays it, on the same frame. Issue 29's targets: O at most 3 s and R at most 1.2 on the
2-core build machine, whatever the session's length.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from calib.calibration import save  # noqa: E402
from drivers.interface import EventPacket, RSFrame  # noqa: E402
from drivers.session.reader import SessionReader  # noqa: E402
from drivers.session.writer import SessionWriter  # noqa: E402
from drivers.sim.rig import SimConfig, SimRig  # noqa: E402
from inference.dataset import true_calibration  # noqa: E402

TIME_HIGH_STEP_US = 4096  # an EVT 3.0 TIME_HIGH word counts in these
WRITER_RECORDS = ("software", "seek")  # the writer adds these itself


def shift_time_high(data: bytes, steps: int) -> bytes:
    """EVT 3.0 bytes with every TIME_HIGH moved `steps` x 4096 us later (mod its 12 bits, as a sensor's counter)."""
    words = np.frombuffer(data, "<u2", count=len(data) // 2).copy()
    high = (words >> 12) == 0x8
    words[high] = 0x8000 | ((words[high] & 0xFFF) + steps) & 0xFFF
    return words.tobytes() + data[len(words) * 2:]


def base_session(path: Path, seconds: float, config: SimConfig) -> None:
    from rig.simulate import simulate_session

    simulate_session(path, config, seconds, truth_per_frame=0)


def long_session(base: Path, out: Path, seconds: float, scale: float, *, seekable: bool) -> tuple[int, int]:
    """`base` repeated until `seconds`, written to `out`; (frames, packets) written."""
    with SessionReader(base) as reader:
        frames, packets, metadata = list(reader.frames()), list(reader.packets()), reader.metadata()
    period_ns = int(np.median(np.diff([f.exposure_start_ns for f in frames])))
    span_us = len(frames) * period_ns / 1000.0
    steps = int(np.ceil(span_us / TIME_HIGH_STEP_US))  # one repeat, in TIME_HIGH steps of the event clock
    repeats = int(np.ceil(seconds * 1e6 / (steps * TIME_HIGH_STEP_US)))
    # Frames and packets interleaved by host time, as a recorder writes them.
    order = sorted([(f.host_time_ns, 0, i) for i, f in enumerate(frames)]
                   + [(p.host_time_ns, 1, i) for i, p in enumerate(packets)])
    written = [0, 0]
    with SessionWriter(out, seekable=seekable) as writer:
        for name, values in metadata.items():
            if name not in WRITER_RECORDS and name != "truth":
                writer.add_metadata(name, values)
        for k in range(repeats):
            shift_ev_us = k * steps * TIME_HIGH_STEP_US
            shift_rs_ns = int(round(shift_ev_us * scale * 1000))
            shift_host_ns = shift_ev_us * 1000
            for _, kind, i in order:
                if kind == 0:
                    f = frames[i]
                    writer.write_frame(RSFrame(
                        image=f.image, pixel_format=f.pixel_format, bit_depth=f.bit_depth,
                        frame_id=f.frame_id + k * len(frames), exposure_start_ns=f.exposure_start_ns + shift_rs_ns,
                        exposure_ns=f.exposure_ns, line_time_ns=f.line_time_ns, readout=f.readout,
                        host_time_ns=f.host_time_ns + shift_host_ns))
                    written[0] += 1
                else:
                    p = packets[i]
                    writer.write_packet(EventPacket(
                        data=shift_time_high(p.data, k * steps), seq=p.seq + k * len(packets), width=p.width,
                        height=p.height, host_time_ns=p.host_time_ns + shift_host_ns, encoding=p.encoding))
                    written[1] += 1
    return written[0], written[1]


def model_seconds(session: Path, calib: Path, frame: int) -> float:
    """The bundled model's own time on `frame` (one target in its window) in a fresh process: its first call,
    as `rig correct` pays it (TorchScript optimizes on its first runs); planning and the window excluded."""
    done = subprocess.run([sys.executable, __file__, "--model-only", str(session), str(calib), str(frame)],
                          capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise SystemExit(f"bench_shards: timing the model failed: {(done.stderr or done.stdout).strip()[-400:]}")
    return float(done.stdout.split()[-1])


def _model_only(session: str, calib: str, frame: int) -> None:
    from inference.pipeline import correct_window
    from inference.plan import TargetTimes, plan_correction
    from inference.unroller import Unroller
    from inference.windows import windows

    unroller = Unroller.load(None, device="cpu")
    window = next(windows(plan_correction(session, calib, times=TargetTimes.parse("1"),
                                          frames=slice(frame, frame + 1))))
    started = time.perf_counter()
    correct_window(unroller, window)
    print(f"{time.perf_counter() - started:.4f}")


def command_seconds(session: Path, calib: Path, frame: int, out: Path) -> float:
    command = [str(ROOT / ".venv" / "bin" / "rig"), "correct", str(session), "--calib", str(calib),
               "--frames", f"{frame}:{frame + 1}", "--times", "1", "--outputs", "png", "--out", str(out)]
    started = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    seconds = time.perf_counter() - started
    if done.returncode != 0:
        raise SystemExit(f"bench_shards: {' '.join(command)} failed: {(done.stderr or done.stdout).strip()[-400:]}")
    return seconds


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--model-only"]:
        _model_only(argv[1], argv[2], int(argv[3]))
        return 0
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="length of the long session (default 60)")
    parser.add_argument("--base-seconds", type=float, default=2.0, help="simulated seconds it repeats (default 2)")
    parser.add_argument("--work", type=Path, help="folder for the sessions (default: a temporary one)")
    args = parser.parse_args(argv)
    work = args.work or Path(tempfile.mkdtemp(prefix="bench_shards_"))
    work.mkdir(parents=True, exist_ok=True)
    config = SimConfig()
    calibration = true_calibration(SimRig(config))
    calib = save(calibration, work / "calib.json")
    base = work / "base.mcap"
    if not base.exists():
        started = time.perf_counter()
        base_session(base, args.base_seconds, config)
        print(f"base session: {args.base_seconds:g} s simulated in {time.perf_counter() - started:.1f} s")
    results = {}
    for seekable in (True, False):
        name = "seekable" if seekable else "old-format"
        session = work / f"long_{name}.mcap"
        started = time.perf_counter()
        n_frames, n_packets = long_session(base, session, args.seconds, calibration.clock_scale, seekable=seekable)
        print(f"{name}: {n_frames} frames, {n_packets} packets, {session.stat().st_size / 1e9:.2f} GB written in "
              f"{time.perf_counter() - started:.1f} s")
        first = command_seconds(session, calib, 0, work / f"out_{name}_first")
        last = command_seconds(session, calib, n_frames - 1, work / f"out_{name}_last")
        model = max(model_seconds(session, calib, 0), model_seconds(session, calib, n_frames - 1))
        results[name] = (first, last, model)
        print(f"{name}: first_s={first:.2f} last_s={last:.2f} ratio={last / first:.2f} model_s={model:.2f} "
              f"overhead_s={max(first, last) - model:.2f}")
    first, last, model = results["seekable"]
    print(f"summary: first_s={first:.2f} last_s={last:.2f} ratio={last / first:.2f} "
          f"overhead_s={max(first, last) - model:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
