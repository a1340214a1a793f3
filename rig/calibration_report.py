"""The calibration quality page `rig calibrate` writes beside the calibration file (CALIB.quality.html).

One self-contained page (no server, no network) a person reads after a calibration session: the verdict
and what to redo first, then where the board's corners fell on each sensor, the transfer error of each
pose, the sync residuals over time, and the step plots. The facts are `calib.quality`'s, which the
calibration file also holds under `quality`.
"""

from __future__ import annotations

import html
import os
from pathlib import Path

from rig.report import _CSS, _figure, _table

__all__ = ["write_quality_page"]

_STEP_PLOTS = (("coverage", "board corners on each sensor, one colour per pose (red: a quarter without any)"),
               ("poses", "transfer error per pose"),
               ("sync", "time sync residuals over the session"),
               ("line_time", "line time: LED edge time against band row"),
               ("homography", "homography residuals over the RS frame"))


def write_quality_page(calibration_path: str | os.PathLike, quality) -> Path:
    """Write CALIB.quality.html for `quality` (a `calib.quality.CalibrationQuality`); returns its path."""
    calibration_path = Path(calibration_path)
    out = calibration_path.with_suffix(".quality.html")
    title = f"Calibration quality: {calibration_path.name}"
    parts = [f"<h1>{html.escape(title)}</h1>", _verdict(quality), *_coverage(quality), *_poses(quality),
             *_sync(quality)]
    plots = [(caption, calibration_path.with_suffix(f".{name}.png")) for name, caption in _STEP_PLOTS]
    parts += ["<h2>Plots</h2>", *(_figure(caption, path) for caption, path in plots if path.is_file())]
    out.write_text("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
                   '<link rel="icon" href="data:,">'  # nothing leaves the file
                   f"<title>{html.escape(title)}</title><style>{_CSS}"
                   ".ok{border-left:6px solid #1e8449}.redo{border-left:6px solid #c0392b}"
                   ".verdict{background:#fff;padding:.6em 1em;margin:1em 0}</style></head><body>\n"
                   + "\n".join(parts) + "\n</body></html>\n")
    return out


def _verdict(quality) -> str:
    limits = _limits(quality)
    if quality.complete and not quality.refused:
        return f'<div class="verdict ok"><b>Good.</b> {html.escape(quality.verdict)}</div>' + limits
    items = "".join(f"<li>{html.escape(line)}</li>" for line in quality.redo)
    items += "".join(f"<li>{html.escape(part)} refused, not written: {html.escape(why)}</li>"
                     for part, why in quality.refused.items())
    return f'<div class="verdict redo"><b>Redo before you rely on it:</b><ul>{items}</ul></div>' + limits


def _limits(quality) -> str:
    """What this rig cannot reach whatever the take (calib.quality.Limit), and what it can."""
    if not quality.limits:
        return ""
    items = "".join(f"<li>{html.escape(limit.line)}</li>" for limit in quality.limits)
    return f'<div class="verdict redo"><b>Limited by the rig:</b><ul>{items}</ul></div>'


def _coverage(quality) -> list[str]:
    rows = [(sensor, ", ".join(f"{q} {n}" for q, n in c["quarters"].items()) + f" corners; {c['covered_pct']:.0f}% "
             f"of a {len(c['grid'])}x{len(c['grid'])} grid") for sensor, c in quality.coverage.items()]
    return ["<h2>Coverage</h2>", _table(rows)]


def _poses(quality) -> list[str]:
    if not quality.poses:
        return []
    header = "<tr><th>pose</th><th>where (RS)</th><th>s into the board views</th><th>blinks</th><th>corners</th>" \
             "<th>RMS transfer</th></tr>"
    rows = "".join(f"<tr><td>{p.index + 1}</td><td>{p.where}</td><td>{p.t_s[0]:.1f} to {p.t_s[1]:.1f}</td>"
                   f"<td>{p.views}</td><td>{p.corners}</td><td>{p.rms_px:.3f} px</td></tr>" for p in quality.poses)
    return ["<h2>Poses</h2>", f"<table>{header}{rows}</table>"]


def _sync(quality) -> list[str]:
    s = quality.sync
    if not s:
        return []
    parts = ["<h2>Time sync</h2>", _table([("method", s["method"]), ("pairs", s["pairs"]),
                                           ("residual RMS", f"{s['rms_us']:.3f} us"),
                                           ("largest residual", f"{s['max_us']:.3f} us"), ("outliers", s["outliers"])])]
    if s["by_time"]:
        rows = [(f"{t0:.1f} to {t1:.1f} s", f"{rms:.3f} us RMS over {n} pairs") for t0, t1, rms, n in s["by_time"]]
        parts.append("<h3>Over time</h3>" + _table(rows))
    return parts
