"""Recorder throughput on a worst-case rig: EVT3 at 50 Mev/s plus 2880x1860 8-bit Bayer frames at 20 fps.

Synthetic payloads (sensor-like EVT3 words, noisy textured Bayer frames) are fed to the real
recorder and session writer on 2 threads plus the writer thread:

* as fast as possible (the sources wait for the writer): the real-time factor, i.e. seconds of
  rig data recorded per second of wall time (target >= 3x with the default compression);
* paced at 1x as live cameras (a full queue drops): the drops (target 0).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.events import EVENT_DTYPE  # noqa: E402
from drivers.interface import Backend, DeviceInfo, EventPacket, RSFrame  # noqa: E402
from drivers.replay import paced  # noqa: E402
from drivers.session.writer import SessionWriter  # noqa: E402
from drivers.stream_encoder import StreamEncoder  # noqa: E402
from rig.recorder import record  # noqa: E402

WIDTH, HEIGHT, FPS = 2880, 1860, 20
EV_W, EV_H, EV_RATE, PACKET_US = 1280, 720, 50e6, 2000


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
    def __init__(self, backend: str, seconds: float, pace: float | None, payload) -> None:
        self.info = DeviceInfo(model="synthetic", serial="0", width=WIDTH, height=HEIGHT, backend=backend)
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
        items = (EventPacket(data=d, seq=k, width=EV_W, height=EV_H, host_time_ns=k * PACKET_US * 1000)
                 for k, d in enumerate(self.payload))
        return paced(items, lambda p: p.host_time_ns, self.pace) if self.pace else items


def run(seconds: float, compression: str, pace: float | None, packets, frames) -> tuple[float, object, int]:
    backend = "lucid" if pace else "sim"  # live cameras drop when the queue is full; sim sources wait
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench.mcap"
        writer = SessionWriter(out, compression=compression)
        start = time.perf_counter()
        with FakeRS(backend, seconds, pace, frames) as rs, FakeEvents(backend, seconds, pace, packets) as ev:
            result = record(writer, rs, ev)
        return time.perf_counter() - start, result, out.stat().st_size


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=4.0, help="seconds of rig data")
    parser.add_argument("--compression", default="zstd", choices=["zstd", "lz4", "none"])
    args = parser.parse_args()
    packets, frames = synthetic_packets(args.seconds), synthetic_frames()
    mb_s = (sum(len(p) for p in packets) / args.seconds + frames[0].nbytes * FPS) / 1e6
    print(f"rig data rate: {mb_s:.0f} MB/s (EVT3 {EV_RATE / 1e6:.0f} Mev/s + {WIDTH}x{HEIGHT} Bayer8 @ {FPS} fps)")
    for compression in dict.fromkeys([args.compression, "lz4", "none"]):
        wall, result, size = run(args.seconds, compression, None, packets, frames)
        print(f"as fast as possible, {compression:4s}: {args.seconds / wall:.2f}x real time "
              f"({wall:.2f} s for {args.seconds:.1f} s, file {size / 1e6:.0f} MB)")
    wall, result, _ = run(args.seconds, args.compression, 1.0, packets, frames)
    print(f"paced at 1x as live cameras, {args.compression}: drops frames {result.frames.dropped}, "
          f"event packets {result.events.dropped} (target 0)")


if __name__ == "__main__":
    main()
