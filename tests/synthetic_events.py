"""Random but valid event streams for codec tests."""

from __future__ import annotations

import numpy as np

from drivers import EVENT_DTYPE, TRIGGER_DTYPE


def random_stream(seed: int, n: int, *, width: int, height: int, t0: int, max_gap: int,
                  runs: bool, n_triggers: int, max_id: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    cd = np.zeros(n, EVENT_DTYPE)
    cd["t"] = t0 + np.cumsum(rng.integers(0, max_gap + 1, n))
    cd["y"] = rng.integers(0, height, n)
    cd["x"] = rng.integers(0, width, n)
    cd["p"] = rng.integers(0, 2, n)
    if runs and n > 8:
        # Sensor-like rows: runs of neighbouring pixels at one time, which the encoder vectorises.
        cd["t"][1:8] = cd["t"][0]
        cd["y"][1:8] = cd["y"][0]
        cd["p"][1:8] = cd["p"][0]
        cd["x"][:8] = np.minimum(np.arange(8) * 3 + (cd["x"][0] % max(width - 24, 1)), width - 1)
    tr = np.zeros(n_triggers, TRIGGER_DTYPE)
    if n_triggers:
        span = int(cd["t"][-1]) if n else t0 + 1000
        tr["t"] = np.sort(rng.integers(t0, span + 1, n_triggers))
        tr["p"] = rng.integers(0, 2, n_triggers)
        tr["id"] = rng.integers(0, max_id + 1, n_triggers)
    return cd, tr
