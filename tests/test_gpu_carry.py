"""The GPU training path (`benchmarks/gpu_carry.py`) needs only the device image and the carried wheels."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from gpu_carry import ABSENT_THERE, CARRIED, pinned  # noqa: E402

PROBE = """
import sys
for name in {absent!r}:
    sys.modules[name] = None  # an import of it raises ImportError, as on the GPU image
sys.path.insert(0, {root!r})
import runpy
import inference.dataset, inference.evaluate, inference.export, inference.photos, inference.train
sys.argv = ["train_photo_model.py", "--help"]
try:
    runpy.run_path({script!r}, run_name="__main__")
except SystemExit as stop:
    sys.exit(stop.code)
"""


def test_training_path_imports_nothing_the_gpu_image_lacks_beyond_the_carried_wheels():
    code = PROBE.format(absent=ABSENT_THERE, root=str(ROOT), script=str(ROOT / "benchmarks/train_photo_model.py"))
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "--budget" in done.stdout


def test_carried_wheels_are_distributions_installed_here():
    """Each name is a real distribution of this venv (a misspelt one raises), pinned at its version here."""
    versions = dict(p.split("==") for p in pinned())
    assert list(versions) == list(CARRIED)
