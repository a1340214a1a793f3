"""`rig demo` end to end: simulate, calibrate, record, correct; the report shows the gain (about two minutes)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rig.cli import main


@pytest.mark.slow
def test_demo_end_to_end(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    for key in ("psnr_rs", "psnr_corrected", "ssim_rs", "ssim_corrected", "homography_rms_px",
                "sync_offset_error_us", "line_time_error_pct", "timings"):
        assert key in report, key
    assert report["psnr_corrected"] >= report["psnr_rs"] + 1.0
    assert report["homography_rms_px"] < 0.5 and report["sync_offset_error_us"] < 10
    assert report["line_time_error_pct"] < 0.2
    for path in report["outputs"].values():
        assert Path(path).exists(), path
    printed = capsys.readouterr().out
    assert "side_by_side" in printed and "report" in printed
