"""Decode speed of our RAW readers against faery (Rust) on the same large files, in one run.

Builds large inputs by repeating the payload of the shared samples (EVT3 sample x20, about
4.4 M events; EVT2 sample x20, about 10.8 M), then times decoding from disk (page cache warm)
with ours and with faery, best of several runs, one thread each, in two modes:

* stream: packets of events, each looked at and dropped (faery's iterator; our `iter_events`
  with its default chunk size, then with each size of `--chunks`). This is how a long
  recording is processed.
* whole: one array of every event in the file (our `read_events`; faery's packets
  concatenated). Here writing ~16 bytes per event into fresh memory costs as much as decoding.

Prints Mev/s and the ratio ours/faery. Needs the `bench` extra (faery): `make bench`.

Targets (issue 2): EVT3 >= 2x faery and >= 150 Mev/s; EVT2 >= 1x faery; (issue 19) the same with
`iter_events`' default chunk size. Ours and faery are timed alternately, so a shared CPU slows both alike.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import drivers  # noqa: E402
import drivers.event_files  # noqa: E402

SHARED = ROOT.parent / "shared" / "data" / "prophesee"
CASES = [("EVT3", "expelliarmus__evt3_sample.raw", (1280, 720), "evt3"),
         ("EVT2", "expelliarmus__evt2_sample.raw", (640, 480), "evt2")]


def build_repeated(src: Path, repeats: int, out: Path) -> Path:
    header = drivers.read_raw_header(src)
    data = src.read_bytes()
    out.write_bytes(data[:header.data_offset] + data[header.data_offset:] * repeats)
    return out


def best_of(fns: list, runs: int) -> list[tuple[float, int]]:
    """Best time and result of each function; runs alternate between them, so a busy (shared) CPU
    slows both sides of a ratio alike."""
    best, counts = [float("inf")] * len(fns), [0] * len(fns)
    for _ in range(runs):
        for i, fn in enumerate(fns):
            start = time.perf_counter()
            counts[i] = fn()
            best[i] = min(best[i], time.perf_counter() - start)
    return list(zip(best, counts, strict=True))


def ours_whole(path: Path) -> int:
    return len(drivers.read_events(path).cd)


def ours_stream(path: Path, chunk_bytes: int | None = None) -> int:
    kwargs = {} if chunk_bytes is None else {"chunk_bytes": chunk_bytes}
    return sum(len(chunk.cd) for chunk in drivers.iter_events(path, **kwargs))


def _kib(n: int) -> str:
    return f"{n >> 20} MiB" if n >= 1 << 20 else f"{n >> 10} KiB"


def faery_stream(path: Path, dims: tuple[int, int], version: str) -> int:
    import faery

    n = 0
    with faery.evt.Decoder(path, dimensions_fallback=dims, version_fallback=version) as decoder:
        for packet in decoder:
            n += len(packet["events"])
    return n


def faery_whole(path: Path, dims: tuple[int, int], version: str) -> int:
    import faery
    import numpy as np

    with faery.evt.Decoder(path, dimensions_fallback=dims, version_fallback=version) as decoder:
        return len(np.concatenate([packet["events"] for packet in decoder]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--chunks", default="64,256,1024,4096",
                        help="stream chunk sizes in KiB to time besides the default")
    args = parser.parse_args()
    if not SHARED.is_dir():
        sys.exit(f"bench_decode: samples not found at {SHARED}")
    try:
        import faery  # noqa: F401
        have_faery = True
    except ImportError:
        have_faery = False
        print("faery is not installed (pip install faery==0.7.1, or `make bench`): printing ours only")
    with tempfile.TemporaryDirectory() as tmp:
        for name, sample, dims, version in CASES:
            path = build_repeated(SHARED / sample, args.repeats, Path(tmp) / f"big_{name}.raw")
            ours_whole(path)  # compile / load the cached kernels outside the timing
            size = f"{name}: {path.stat().st_size / 1e6:.1f} MB"
            default = drivers.event_files.DEFAULT_CHUNK_BYTES
            modes = [(f"stream, default {_kib(default)} chunks", ours_stream, faery_stream)]
            sizes = [int(k) << 10 for k in args.chunks.split(",") if k]
            modes += [(f"stream, {_kib(n)} chunks", lambda p, n=n: ours_stream(p, n), faery_stream) for n in sizes]
            modes.append(("whole", ours_whole, faery_whole))
            for mode, ours, peer in modes:
                fns = [lambda p=path, f=ours: f(p)]
                if have_faery:
                    fns.append(lambda p=path, f=peer, d=dims, v=version: f(p, d, v))
                (t_ours, n_ours), *theirs = best_of(fns, args.runs)
                line = f"{size} {mode:26s} | ours {n_ours / t_ours / 1e6:6.1f} Mev/s ({n_ours / 1e6:.2f} M events)"
                if theirs:
                    t_f, n_f = theirs[0]
                    line += (f" | faery {n_f / t_f / 1e6:6.1f} Mev/s ({n_f / 1e6:.2f} M events)"
                             f" | ours/faery {t_f / t_ours * n_ours / n_f:.2f}x")
                print(line, flush=True)

if __name__ == "__main__":
    main()
