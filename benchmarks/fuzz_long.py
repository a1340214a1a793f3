"""The long fuzz run: every fuzzing property of the test suite with a large example budget.

    python benchmarks/fuzz_long.py [--scale 50]

Runs the hypothesis properties of `tests/` (event codecs on random and mutated real files,
chunked decoding, write/read round trips, session MCAP mutations (read whole or refused, never
short) and their recovery, damaged ranges and prefixes of sessions and of a ROS 2 bag, calibration JSON, rig.toml)
with RIG_FUZZ_SCALE times the suite's budget, and prints how many examples ran and whether any
property failed. A failure prints hypothesis's minimal example: fix it, then add it to the suite
as a regression test (`@example(...)` or a plain test).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FILES = ["tests/test_bad_input.py", "tests/test_fuzz_files.py", "tests/test_no_silent_loss.py", "tests/test_recover.py",
         "tests/test_roundtrip.py", "tests/test_streaming.py"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", type=float, default=50.0, help="times the suite's example budget")
    args = parser.parse_args()
    start = time.perf_counter()
    command = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--hypothesis-show-statistics", *FILES]
    proc = subprocess.run(command, cwd=ROOT, env={**os.environ, "RIG_FUZZ_SCALE": str(args.scale)},
                          capture_output=True, text=True)
    counts = re.findall(r"(\d+) passing, (\d+) failing", proc.stdout)
    examples, failing = sum(int(p) for p, _ in counts), sum(int(f) for _, f in counts)
    summary = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else "?"
    print(f"fuzz: {examples} passing examples, {failing} failing, scale {args.scale:g}, "
          f"{time.perf_counter() - start:.0f} s; pytest: {summary}")
    if proc.returncode != 0:
        print(proc.stdout[-6000:])
        sys.exit(1)


if __name__ == "__main__":
    main()
