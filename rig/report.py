"""One self-contained HTML page for a corrected session: videos, stills, scores, calibration, provenance.

    build_report("scene.mcap", "calib.json", correction_report, "corrected/index.html")

Everything the page shows is inside the file (videos and images as base64 data URIs, CSS inline,
no script, nothing fetched), so it opens from disk in any browser, with no server and no network,
and can be mailed or archived as one file. Sessions from the simulator also get the scores against
their ground truth and the calibration's errors against the simulated rig.
"""

from __future__ import annotations

import base64
import datetime
import hashlib
import html
import io
import json
import os
import platform
from importlib import metadata
from pathlib import Path

import numpy as np

from calib.calibration import load as load_calibration
from drivers.session.header import SessionHeader
from drivers.session.reader import SessionReader

__all__ = ["build_report", "file_digest", "render_report"]

MAX_VIDEO_FRAMES = 240  # GS frames in the comparison video: keeps the page a few MB for long sessions
_PLOTS = (("sync", "time sync: residuals of the trigger / content pairing"),
          ("line_time", "line time: LED edge time against band row"),
          ("homography", "homography: board corners mapped event -> RS"))


def file_digest(path: str | os.PathLike) -> str:
    """SHA-256 of a file, hex."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _data_uri(path: Path, mime: str) -> str:
    return f"data:{mime};base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _png_uri(figure) -> str:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=100)
    return "data:image/png;base64," + base64.b64encode(buffer.getvalue()).decode("ascii")


def _scores_plot(per_frame: list[dict]) -> str | None:
    """PSNR and SSIM per RS frame, RS input against corrected, as a PNG data URI (None without truth)."""
    from matplotlib.figure import Figure  # no pyplot: no global backend state
    from matplotlib.ticker import MaxNLocator

    scored = [r for r in per_frame if "psnr_rs" in r]
    if not scored:
        return None
    frames = [r["frame"] for r in scored]
    figure = Figure(figsize=(10, 3.2), layout="constrained")
    for axis, key, unit in zip(figure.subplots(1, 2), ("psnr", "ssim"), ("dB", ""), strict=True):
        axis.plot(frames, [r[f"{key}_rs"] for r in scored], "o-", color="#c0392b", label="RS input")
        axis.plot(frames, [r[f"{key}_corrected"] for r in scored], "o-", color="#1e8449", label="corrected")
        axis.set_xlabel("RS frame")
        axis.xaxis.set_major_locator(MaxNLocator(integer=True))  # frames are whole: no tick at frame 2.5
        axis.set_ylabel(f"{key.upper()} {unit}".strip())
        axis.grid(alpha=0.3)
        axis.legend()
    return _png_uri(figure)


def _sim_truth_errors(session: Path, calibration) -> dict | None:
    """The calibration against the simulated rig that recorded `session`, or None for a real session."""
    from drivers.sim import SimConfig, SimRig
    from rig.demo import calibration_errors

    with SessionReader(session) as reader:
        sim_config = SessionHeader.read(reader).sim_config
    if sim_config is None:
        return None
    try:
        rig = SimRig(SimConfig.from_dict(sim_config))
        return calibration_errors(calibration, rig)
    except (ValueError, TypeError, KeyError, np.linalg.LinAlgError):
        return None


def _versions() -> dict:
    out = {"python": platform.python_version()}
    for package in ("hybrid-rig", "torch", "av", "numpy", "opencv-contrib-python-headless"):
        try:
            out[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            pass
    return out


def _table(rows: list[tuple[str, object]]) -> str:
    cells = "".join(f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(str(v))}</td></tr>" for k, v in rows)
    return f"<table>{cells}</table>"


_UNITS = (("_us", "us", 4), ("_px", "px", 3), ("_rows", "rows", 4), ("_ppm", "ppm", 3))


def _fmt(key: str, value) -> str:
    """A number for people: its unit from the key's suffix and digits to its precision, so that a clock scale
    of 0.99998 or a line time of 40.0014 us is never rounded to a bare 1 or 40."""
    if isinstance(value, bool) or not isinstance(value, float):
        return str(value)
    if key == "scale":
        return f"{value:.9f} ({(value - 1) * 1e6:+.3f} ppm)"
    if key == "disagreement":
        return f"{value:+.4%}"
    for suffix, unit, digits in _UNITS:
        if key.endswith(suffix):
            return f"{value:.{digits}f} {unit}"
    return f"{value:.6g}"


def _label(key: str) -> str:
    """A key as words, without the unit suffix that its formatted value already shows."""
    for suffix, _, _ in _UNITS:
        key = key.removesuffix(suffix)
    return key.replace("_", " ")


def _clock_text(clock: dict) -> str:
    """The clock a correction used (its own sync, or the calibration's), as one line of named values."""
    if not clock:
        return "the calibration's"
    source = clock.get("source")
    rest = "; ".join(f"{_label(key)} {_fmt(key, value)}" for key, value in clock.items()
                     if key != "source" and value is not None)
    return f"from {source}: {rest}" if source else rest


_CSS = """
body{font-family:system-ui,sans-serif;margin:0 auto;max-width:1280px;padding:1em 2em;color:#222;background:#fafafa}
h1{font-size:1.6em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
video,img{max-width:100%;display:block;background:#000}figure{margin:1em 0}figcaption{color:#555;margin-top:.3em}
table{border-collapse:collapse;margin:.5em 0}th,td{border:1px solid #ddd;padding:.25em .6em;text-align:left;
vertical-align:top;font-variant-numeric:tabular-nums}th{background:#f0f0f0;font-weight:600}
.big{display:flex;gap:2em;flex-wrap:wrap}.big div{background:#fff;border:1px solid #ddd;padding:.6em 1.2em}
.big b{font-size:1.6em;display:block}code{background:#eee;padding:0 .3em}.plots img{margin-bottom:1em}
"""


def _figure(caption: str, path: Path, *, video: bool = False, name: bool = True) -> str:
    """One embedded video or PNG with its caption (and its file name, `name`)."""
    label = html.escape(caption) + (f" (<code>{html.escape(path.name)}</code>)" if name else "")
    if video:
        media = (f'<video controls autoplay muted loop playsinline preload="auto" '
                 f'src="{_data_uri(path, "video/mp4")}"></video>')
    else:
        media = f'<img alt="{html.escape(caption)}" src="{_data_uri(path, "image/png")}">'
    return f"<figure>{media}<figcaption>{label}</figcaption></figure>"


def _summary_section(correction: dict) -> list[str]:
    """The headline numbers: scores against the truth where there is one, and what was made."""
    summary = [("RS frames corrected", correction["frames"]), ("GS frames made", correction["gs_frames"])]
    if "psnr_rs" in correction:
        summary = [("PSNR, RS input", f"{correction['psnr_rs']:.2f} dB"),
                   ("PSNR, corrected", f"{correction['psnr_corrected']:.2f} dB"),
                   ("SSIM, RS input", f"{correction['ssim_rs']:.3f}"),
                   ("SSIM, corrected", f"{correction['ssim_corrected']:.3f}"), *summary]
    parts = ['<div class="big">' + "".join(f"<div>{html.escape(k)}<b>{html.escape(str(v))}</b></div>"
                                           for k, v in summary) + "</div>"]
    if "psnr_rs" in correction:
        parts.append("<p>Scores are against the simulator's global-shutter ground truth, on luma, averaged over "
                     "each RS frame's GS frames.</p>")
    return parts


def _media_section(videos: list[tuple[str, Path]], stills: list[tuple[str, Path]]) -> list[str]:
    parts = ["<h2>Videos</h2>", *(_figure(caption, path, video=True) for caption, path in videos)]
    if stills:
        parts += ["<h2>Side by side</h2>", *(_figure(caption, path, name=False) for caption, path in stills)]
    return parts


def _scores_section(correction: dict) -> list[str]:
    plot = _scores_plot(correction.get("per_frame", []))
    if not plot:
        return []
    return ["<h2>Scores per frame</h2>",
            f'<figure><img alt="PSNR and SSIM per frame" src="{plot}"><figcaption>PSNR and SSIM of each RS frame '
            "(red) and of its corrected GS frames (green) against the truth</figcaption></figure>"]


def _calibration_section(calibration: dict, calibration_path: Path, correction: dict,
                         truth_errors: dict | None) -> list[str]:
    """The calibration's numbers, residuals and plots, and its errors against a simulated rig's truth."""
    clock = calibration.get("clock") or {}
    h = calibration.get("homography_event_to_rs")
    rows = [("file", calibration_path), ("RS camera", "x".join(map(str, calibration.get("rs_size", [])))),
            ("event sensor", "x".join(map(str, calibration.get("event_size", []))))]
    if clock:
        rows += [("clock drift", f"{(clock['scale'] - 1) * 1e6:+.3f} ppm (scale {clock['scale']:.9f})"),
                 ("clock offset", f"{clock['offset_us']:.3f} us")]
    if calibration.get("line_time_us") is not None:
        rows.append(("line time", f"{calibration['line_time_us']:.4f} us"))
    if h is not None:
        rows.append(("homography event -> RS", " / ".join(" ".join(f"{v:+.5g}" for v in row) for row in h)))
    rows.append(("clock used for this session", _clock_text(correction.get("clock") or {})))
    quality = calibration.get("quality")
    if isinstance(quality, dict) and quality.get("verdict"):
        rows.append(("calibration session's quality", quality["verdict"]))
    parts = ["<h2>Calibration</h2>", _table(rows)]
    residuals = calibration.get("residuals") or {}
    if residuals:
        parts.append("<h3>Residuals</h3>" + _table([(f"{step}: {key}", _fmt(key, value)) for step, values in
                                                   residuals.items() if isinstance(values, dict)
                                                   for key, value in values.items()
                                                   if isinstance(value, int | float | str | bool)]))
    if truth_errors:
        parts.append("<h3>Errors against the simulated rig's truth</h3>" + _table([
            ("homography", f"{truth_errors['homography_rms_px']:.3f} px RMS over the RS frame"),
            ("clock offset", f"{truth_errors['sync_offset_error_us']:.3f} us (worst over 0 to 5 s)"),
            ("line time", f"{truth_errors['line_time_error_pct']:.4f} %")]))
    plots = [(caption, calibration_path.with_suffix(f".{name}.png")) for name, caption in _PLOTS]
    plots = [(caption, path) for caption, path in plots if path.is_file()]
    if plots:
        parts.append('<div class="plots">' + "".join(_figure(caption, path) for caption, path in plots) + "</div>")
    return parts


def _provenance_section(correction: dict, session: Path, calibration: dict, calibration_path: Path,
                        extra: dict | None) -> list[str]:
    """What made this page: software versions, and the session, calibration and model files with digests."""
    model = Path(correction.get("model") or "")
    rows = [("made", datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M:%S UTC")),
            *((f"software: {k}", v) for k, v in _versions().items()),
            ("session", f"{session} ({session.stat().st_size / 1e6:.1f} MB, SHA-256 {file_digest(session)})"),
            ("calibration", f"{calibration_path} (SHA-256 {file_digest(calibration_path)})"),
            ("calibration recorded from", calibration.get("source_session", "(not recorded)"))]
    if model.is_file():
        rows.append(("model", f"{model} ({model.stat().st_size / 1e6:.1f} MB, SHA-256 {file_digest(model)})"))
    rows += [("device", correction.get("device")),
             ("speed", f"{correction.get('gs_frames_per_s')} GS frames/s ({correction.get('seconds')} s)"),
             ("line time used", _fmt("line_time_us", correction.get("line_time_us")))]
    rows += [(k, v) for k, v in (extra or {}).items()]
    return ["<h2>Provenance</h2>", _table(rows)]


def render_report(*, title: str, correction: dict, session: Path, calibration_path: Path,
                  videos: list[tuple[str, Path]], stills: list[tuple[str, Path]],
                  truth_errors: dict | None = None, extra: dict | None = None) -> str:
    """The page as HTML text; every file it shows is read and embedded now."""
    calibration = json.loads(Path(calibration_path).read_text())
    parts = [f"<h1>{html.escape(title)}</h1>", *_summary_section(correction), *_media_section(videos, stills),
             *_scores_section(correction),
             *_calibration_section(calibration, Path(calibration_path), correction, truth_errors),
             *_provenance_section(correction, Path(session), calibration, Path(calibration_path), extra)]
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            '<meta name="viewport" content="width=device-width, initial-scale=1">'
            '<link rel="icon" href="data:,">'  # no favicon request: nothing leaves the file
            f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>\n"
            + "\n".join(parts) + "\n</body></html>\n")


def _comparison_captions(truth: str | None) -> tuple[str, str]:
    """The comparison video's and still's captions, naming only the columns and rows they have."""
    if truth is None:  # no truth: two columns and the zoom, no error maps
        return ("RS input | corrected, with a 2x zoom on where the two differ most",
                "the middle GS frame: RS input and corrected, full frames and zoom")
    truth = truth.replace("GS truth", "truth")
    return (f"RS input | corrected | {truth}, with a 2x zoom on where the RS input is most wrong, and the error "
            "maps of both against the truth",
            f"the middle GS frame: RS input, corrected and {truth}; full frames, zoom, error maps")


def build_report(session: str | os.PathLike, calibration: str | os.PathLike, correction: dict,
                 out: str | os.PathLike, *, title: str | None = None, extra: dict | None = None,
                 still_name: str = "comparison.png") -> dict:
    """Write comparison.mp4 and the still (`still_name`) beside `out`, then the page at `out`; returns the paths.

    `correction` is the report `inference.pipeline.correct_session` returned for this session and
    calibration; its PNG frames make the comparison video, its gs.mp4 is shown as it is.
    """
    from rig.comparison import write_comparison_video

    session, calibration, out = Path(session), Path(calibration), Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    comparison = {}
    if "png" in correction.get("outputs", {}):
        comparison = write_comparison_video(session, correction, out.parent / "comparison.mp4",
                                            still=out.parent / still_name, max_frames=MAX_VIDEO_FRAMES)
    videos, stills = [], []
    if comparison:
        video_caption, still_caption = _comparison_captions(comparison.get("truth"))
        videos.append((video_caption, Path(comparison["video"])))
        stills.append((still_caption, Path(comparison["still"])))
    if "mp4" in correction.get("outputs", {}):
        videos.append(("the corrected GS video", Path(correction["outputs"]["mp4"])))
    truth_errors = _sim_truth_errors(session, load_calibration(calibration))
    page = render_report(title=title or f"hybrid-rig: {session.name} corrected", correction=correction,
                         session=session, calibration_path=calibration, videos=videos, stills=stills,
                         truth_errors=truth_errors, extra=extra)
    out.write_text(page)
    return {"html": str(out), **({"comparison_video": comparison["video"], "comparison_still": comparison["still"]}
                                 if comparison else {})}
