"""Production calibration does not load the simulator: the clock model lives in drivers/clock.py.

Each check imports modules in a fresh interpreter and lists the `drivers.sim` modules that came
with them, so an import through another module (not only a direct one) is caught too.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

PROBE = """
import importlib, json, sys
for name in sys.argv[1:]:
    importlib.import_module(name)
print(json.dumps(sorted(m for m in sys.modules if m == "drivers.sim" or m.startswith("drivers.sim."))))
"""


def simulator_modules_loaded_by(*modules: str) -> list[str]:
    """The drivers.sim modules a fresh interpreter holds after importing `modules`."""
    done = subprocess.run([sys.executable, "-c", PROBE, *modules], cwd=ROOT, capture_output=True, text=True,
                          timeout=120, check=True)
    return json.loads(done.stdout)


@pytest.mark.parametrize("module", ["calib.calibration", "calib.time_sync", "calib.calibrate", "drivers.clock"])
def test_calibration_does_not_import_the_simulator(module):
    assert simulator_modules_loaded_by(module) == []


def test_the_probe_sees_the_simulator_when_it_is_imported():
    # Without this a probe that never finds anything would pass the test above.
    assert "drivers.sim.clock" in simulator_modules_loaded_by("drivers.sim.rig")


def test_the_simulator_uses_the_core_clock_model():
    from drivers.clock import EventToRSClock
    from drivers.sim.clock import ClockModel

    truth = ClockModel(drift_ppm=20.0).event_to_rs
    assert type(truth) is EventToRSClock
    assert truth.drift_ppm == pytest.approx(20.0, abs=1e-6)
