"""Recorder throughput on a worst-case rig: EVT3 at 50 Mev/s plus 2880x1860 8-bit Bayer frames at 20 fps.

Synthetic payloads (sensor-like EVT3 words, noisy textured Bayer frames, 236 MB/s together) are fed
to the real recorder and session writer, each camera on its own thread:

* as fast as possible (the sources wait for the writer): the real-time factor, i.e. seconds of
  rig data recorded per second of wall time, for each compression (target >= 1.5x with the default);
* the peer: the plain `mcap` library writer (mcap_ros2's Writer over mcap's Writer) on one thread,
  the same payloads interleaved by host time, the same compression (zstd with our settings: mcap's
  writer has no option for them, so the benchmark sets them for that run only); target ratio >= 1.3;
* paced at 1x as live cameras (a full queue drops): drops per stream (target 0), peak RSS (target
  <= 3 GB), the queues' high-water marks, the compression periods and the file size.

The last line is the summary: `summary: paced 60 s drops frames=N packets=M peak_rss_mb=R; fastest
default=X.XXx plain_mcap=Y.YYx ratio=Z.ZZ`. `--seconds` sets every run's length; without it the
fastest runs take 10 s and the paced run 60 s.
"""

from __future__ import annotations

import argparse
import contextlib
import heapq
import os
import resource
import sys
import tempfile
import threading
import time
import types
from pathlib import Path

import mcap.writer
import numpy as np
import zstandard
from mcap_ros2.writer import Writer as Ros2Writer

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.events import EVENT_DTYPE  # noqa: E402
from drivers.interface import Backend, DeviceInfo, EventEncoding, EventPacket, RSFrame  # noqa: E402
from drivers.pacing import paced  # noqa: E402
from drivers.session import messages  # noqa: E402
from drivers.session.writer import COMPRESSIONS, DEFAULT_ZSTD_HASH_LOG, DEFAULT_ZSTD_LEVEL, SessionWriter  # noqa: E402
from drivers.stream_encoder import StreamEncoder  # noqa: E402
from rig.recorder import record  # noqa: E402

WIDTH, HEIGHT, FPS = 2880, 1860, 20
EV_W, EV_H, EV_RATE, PACKET_US = 1280, 720, 50e6, 2000
PACKETS_PER_S = 1_000_000 // PACKET_US


def synthetic_packets(seconds: float, seed: int = 0) -> list[bytes]:
    """Sensor-like EVT3 at EV_RATE: rows of neighbouring pixels firing together (vectorisable)."""
    rng = np.random.default_rng(seed)
    per_packet = int(EV_RATE * PACKET_US * 1e-6)
    encoder = StreamEncoder("EVT3", width=EV_W, height=EV_H)
    block = []
    n_distinct = 50  # 0.1 s of distinct packets, cycled
    for k in range(n_distinct):
        cd = np.zeros(per_packet, EVENT_DTYPE)
        t0 = k * PACKET_US
        cd["t"] = np.sort(rng.integers(t0, t0 + PACKET_US, per_packet))
        runs = per_packet // 4
        cd["y"] = np.repeat(rng.integers(0, EV_H, runs), 4)[:per_packet]
        base = np.repeat(rng.integers(0, EV_W - 8, runs), 4)[:per_packet]
        cd["x"] = base + np.tile([0, 1, 3, 4], runs)[:per_packet]
        cd["p"] = np.repeat(rng.integers(0, 2, runs), 4)[:per_packet]
        order = np.lexsort((cd["x"], cd["y"], cd["t"]))
        block.append(encoder.encode(cd[order]))
    n = int(seconds * 1e6 / PACKET_US)
    return [block[i % n_distinct] for i in range(n)]


def synthetic_frames(n_distinct: int = 4, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:HEIGHT, :WIDTH]
    out = []
    for k in range(n_distinct):
        scene = 110 + 60 * np.sin(xx / (37 + k)) * np.cos(yy / (53 + k))
        out.append(np.clip(scene + rng.normal(0, 4, scene.shape), 0, 255).astype(np.uint8))
    return out


class FakeCamera(Backend):
    def __init__(self, live: bool, seconds: float, pace: float | None, payload) -> None:
        # Live cameras drop when their queue is full; simulated ones wait for the writer.
        self.info = DeviceInfo(model="synthetic", serial="0", width=WIDTH, height=HEIGHT,
                               backend="lucid" if live else "sim", live=live)
        self.seconds, self.pace, self.payload = seconds, pace, payload


class FakeRS(FakeCamera):
    def frames(self):
        period = round(1e9 / FPS)
        items = (RSFrame(image=self.payload[k % len(self.payload)], pixel_format="bayer_rggb8", bit_depth=8,
                         frame_id=k, exposure_start_ns=k * period, exposure_ns=5_000_000, line_time_ns=9_000,
                         host_time_ns=k * period + 1) for k in range(int(self.seconds * FPS)))
        return paced(items, lambda f: f.host_time_ns, self.pace) if self.pace else items


class FakeEvents(FakeCamera):
    def packets(self):
        items = (EventPacket(data=d, seq=k, width=EV_W, height=EV_H, host_time_ns=k * PACKET_US * 1000,
                             encoding=EventEncoding.EVT3)
                 for k, d in enumerate(self.payload))
        return paced(items, lambda p: p.host_time_ns, self.pace) if self.pace else items


class PeakRSS:
    """Samples this process's resident memory every 50 ms while in use (Linux)."""

    def __enter__(self) -> PeakRSS:
        self.peak = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def _sample(self) -> None:
        page = os.sysconf("SC_PAGE_SIZE")
        with open("/proc/self/statm") as statm:  # Linux: size, resident, ... in pages
            while not self._stop.is_set():
                statm.seek(0)
                self.peak = max(self.peak, int(statm.read().split()[1]) * page)
                self._stop.wait(0.05)

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def run_recorder(folder: Path, seconds: float, compression: str, pace: float | None, packets, frames):
    """(wall s, RecordingResult, file bytes, peak RSS bytes, CPU s of the process, CPU s of the writer thread)."""
    out = folder / f"rec-{compression}-{'paced' if pace else 'fast'}.mcap"
    writer = SessionWriter(out, compression=compression)
    with PeakRSS() as rss:
        start, cpu, thread_cpu = time.perf_counter(), cpu_s(), time.thread_time()
        with FakeRS(bool(pace), seconds, pace, frames) as rs, FakeEvents(bool(pace), seconds, pace, packets) as ev:
            result = record(writer, rs, ev)
        wall, cpu, thread_cpu = time.perf_counter() - start, cpu_s() - cpu, time.thread_time() - thread_cpu
    size = out.stat().st_size
    out.unlink()
    return wall, result, size, rss.peak, cpu, thread_cpu


@contextlib.contextmanager
def mcap_zstd_like_ours():
    """mcap's Writer compresses with `zstandard.compress(data)` (level 3): give it our settings, for the peer only."""
    original = mcap.writer.zstandard
    params = zstandard.ZstdCompressionParameters.from_level(DEFAULT_ZSTD_LEVEL, hash_log=DEFAULT_ZSTD_HASH_LOG)
    compressor = zstandard.ZstdCompressor(compression_params=params)  # one thread uses it
    mcap.writer.zstandard = types.SimpleNamespace(compress=compressor.compress)
    try:
        yield
    finally:
        mcap.writer.zstandard = original


def run_plain_mcap(folder: Path, seconds: float, packets, frames) -> int:
    """The peer: one thread, mcap_ros2's Writer (CDR by its generic encoder) over the plain mcap Writer."""
    out = folder / "plain.mcap"
    with mcap_zstd_like_ours(), open(out, "wb") as f:
        writer = Ros2Writer(f, chunk_size=4 << 20, compression=mcap.writer.CompressionType.ZSTD)
        schemas = {name: writer.register_msgdef(name, text) for name, text in messages.MSGDEFS.items()}
        rs = FakeRS(False, seconds, None, frames).frames()
        ev = FakeEvents(False, seconds, None, packets).packets()
        for item in heapq.merge(rs, ev, key=lambda item: item.host_time_ns):
            t = item.host_time_ns
            if isinstance(item, RSFrame):
                image, readout = messages.frame_messages(item)
                writer.write_message(messages.IMAGE_TOPIC, schemas[messages.IMAGE_TYPE], image, t, t, item.frame_id)
                writer.write_message(messages.READOUT_TOPIC, schemas[messages.READOUT_TYPE], readout, t, t,
                                     item.frame_id)
            else:
                writer.write_message(messages.EVENTS_TOPIC, schemas[messages.EVENTS_TYPE],
                                     messages.packet_message(item), t, t, item.seq)
        writer.finish()
    size = out.stat().st_size
    out.unlink()
    return size


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, help="seconds of rig data per run (default: 10 fast, 60 paced)")
    parser.add_argument("--compression", default="zstd", choices=COMPRESSIONS, help="the default's compression")
    parser.add_argument("--dir", type=Path, help="where the session files go (default: a temporary folder)")
    parser.add_argument("--no-paced", action="store_true", help="skip the paced run (its summary fields read n/a)")
    args = parser.parse_args()
    fast_s = args.seconds or 10.0
    paced_s = args.seconds or 60.0
    packets, frames = synthetic_packets(max(fast_s, paced_s)), synthetic_frames()
    mb_s = (sum(len(p) for p in packets[:PACKETS_PER_S]) + frames[0].nbytes * FPS) / 1e6
    print(f"rig data rate: {mb_s:.0f} MB/s (EVT3 {EV_RATE / 1e6:.0f} Mev/s + {WIDTH}x{HEIGHT} Bayer8 @ {FPS} fps); "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        folder = Path(tmp)
        factors = {}
        fast_packets = packets[: int(fast_s * PACKETS_PER_S)]
        for compression in dict.fromkeys([args.compression, *COMPRESSIONS]):
            wall, result, size, peak, cpu, thread_cpu = run_recorder(folder, fast_s, compression, None, fast_packets,
                                                                     frames)
            factors[compression] = fast_s / wall
            # CPU seconds per second of rig data say what an idle host would do, whatever the load now.
            print(f"as fast as possible, {compression:4s}: {fast_s / wall:.2f}x real time "
                  f"({mb_s * fast_s / wall:.0f} MB/s in; {wall:.2f} s for {fast_s:g} s; file {size / 1e6:.0f} MB, "
                  f"peak RSS {peak / 1e6:.0f} MB; CPU {cpu / fast_s:.2f} s per rig s, writer thread "
                  f"{thread_cpu / fast_s:.2f})")
        start, cpu = time.perf_counter(), cpu_s()
        size = run_plain_mcap(folder, fast_s, fast_packets, frames)
        wall, cpu = time.perf_counter() - start, cpu_s() - cpu
        plain = fast_s / wall
        print(f"as fast as possible, plain mcap Writer, one thread, zstd level {DEFAULT_ZSTD_LEVEL} hash_log "
              f"{DEFAULT_ZSTD_HASH_LOG}: {plain:.2f}x "
              f"real time ({wall:.2f} s, file {size / 1e6:.0f} MB; CPU {cpu / fast_s:.2f} s per rig s)")
        drops, peak_mb = ("n/a", "n/a"), "n/a"
        if not args.no_paced:
            wall, result, size, peak, cpu, _ = run_recorder(folder, paced_s, args.compression, 1.0,
                                                            packets[: int(paced_s * PACKETS_PER_S)], frames)
            f, e = result.frames, result.events
            print(f"paced at 1x as live cameras, {args.compression}, {paced_s:g} s: drops frames {f.dropped}, "
                  f"event packets {e.dropped} (target 0); queue high-water frames {f.queue_high_water}/"
                  f"{f.queue_capacity}, packets {e.queue_high_water}/{e.queue_capacity}; file {size / 1e6:.0f} MB; "
                  f"peak RSS {peak / 1e6:.0f} MB; wall {wall:.1f} s; CPU {cpu / paced_s:.2f} s per rig s")
            for period in result.compression:
                print(f"  compression {period['compression']}: from {period['from_s']:.1f} s for "
                      f"{period['seconds']:.1f} s, {period['chunks']} chunks")
            drops, peak_mb = (f.dropped, e.dropped), f"{peak / 1e6:.0f}"
    print(f"process peak RSS (all runs): {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3:.0f} MB")
    default = factors[args.compression]
    print(f"summary: paced {paced_s:g} s drops frames={drops[0]} packets={drops[1]} peak_rss_mb={peak_mb}; "
          f"fastest default={default:.2f}x plain_mcap={plain:.2f}x ratio={default / plain:.2f}")


if __name__ == "__main__":
    main()
