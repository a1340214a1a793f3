"""What a user looks at: H.264 videos, the comparison panels, the report page (in a real browser), the rerun layout."""

from __future__ import annotations

import re
import shutil

import av
import numpy as np
import pytest

from calib.calibration import save
from drivers.interface import LUMA_WEIGHTS
from drivers.sim import EventCameraConfig, RSCameraConfig, SceneConfig, SimConfig, SimRig
from inference.dataset import true_calibration
from inference.video import VideoWriter
from rig.simulate import simulate_session

# A small colour `city` session (the demo's scene): seconds to simulate and correct with the tiny model.
RIG = SimConfig(rs=RSCameraConfig(width=96, height=64, fps=40, line_time_ns=100_000, exposure_ns=1_000_000,
                                  pixel_format="rgb8"),
                events=EventCameraConfig(width=100, height=70), scene=SceneConfig(name="city", speed=300, color=True),
                seed=3)
CHROMIUM_FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking",
                  "--disable-component-update", "--disable-sync"]


def _probe(path) -> tuple[str, str, int, int, int]:
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        frames = sum(1 for _ in container.decode(video=0))
        return stream.codec_context.name, stream.codec_context.pix_fmt, stream.width, stream.height, frames


def test_video_is_h264_yuv420p_with_even_size(tmp_path):
    rng = np.random.default_rng(0)
    with VideoWriter(tmp_path / "mono.mp4", fps=10) as video:
        for _ in range(5):
            video.write(rng.integers(0, 256, (33, 51), np.uint8))  # odd sizes: padded to 52x34
    assert _probe(tmp_path / "mono.mp4") == ("h264", "yuv420p", 52, 34, 5)
    with VideoWriter(tmp_path / "rgb.mp4", fps=29.97) as video:
        frame = np.zeros((40, 64, 3), np.uint8)
        frame[:, :32, 0] = 255  # left half red, right half black
        for _ in range(3):
            video.write(frame)
    with av.open(str(tmp_path / "rgb.mp4")) as container:
        decoded = next(container.decode(video=0)).to_ndarray(format="rgb24")
    assert decoded[:, :28, 0].mean() > 200 and decoded[:, :28, 1:].mean() < 40 and decoded[:, 36:].mean() < 20
    empty = VideoWriter(tmp_path / "none.mp4")
    assert empty.close() is None and not (tmp_path / "none.mp4").exists()  # no frame, no file
    with VideoWriter(tmp_path / "bad.mp4") as video:
        video.write(np.zeros((8, 8), np.uint8))
        with pytest.raises(ValueError, match="8x8 video"):
            video.write(np.zeros((8, 10), np.uint8))
        with pytest.raises(ValueError, match="uint8"):
            video.write(np.zeros((8, 8), np.float32))


def test_video_that_cannot_be_written_is_one_line_naming_the_file(tmp_path):
    from drivers.errors import RigError

    path = tmp_path / "missing" / "gs.mp4"  # FFmpeg opens the file lazily: the error may come at any frame or close
    with pytest.raises(RigError, match=r"missing/gs.mp4: cannot write the video \(No such file"):
        with VideoWriter(path) as video:
            for _ in range(3):
                video.write(np.zeros((8, 8), np.uint8))


def test_city_scene_leans_under_rolling_shutter():
    """The demo's scene: in the RS frame the street's verticals lean, each row shifted by speed x its delay."""
    import cv2

    from drivers.sim.rs_camera import render_rs_image
    from drivers.sim.scenes import make_scene

    speed, line_s = 1000.0, 100e-6
    scene = make_scene("city", (160, 90), speed=speed, color=True)
    config = RSCameraConfig(width=160, height=90, line_time_ns=100_000, exposure_ns=200_000, pixel_format="rgb8")
    rs = render_rs_image(scene, config, 0.1)
    truth = scene.render(0.1 + 45 * line_s + 100e-6)  # row 45's mid-exposure: the GS moment it agrees with
    assert rs.shape == (90, 160, 3) and np.ptp(rs[..., 0] - rs[..., 2]) > 0.3  # colour
    luma = LUMA_WEIGHTS
    shifts, expected = [], []
    for top in (15, 30, 55, 65):
        band = slice(top, top + 10)
        (dx, _), _ = cv2.phaseCorrelate((truth[band] @ luma).astype(np.float64), (rs[band] @ luma).astype(np.float64))
        shifts.append(dx)
        expected.append(-speed * (top + 4.5 - 45) * line_s)  # content moves left: later rows further left
    assert shifts == sorted(shifts, reverse=True)
    lean, true_lean = shifts[0] - shifts[-1], expected[0] - expected[-1]
    assert true_lean > 4 and abs(lean - true_lean) < 0.25 * true_lean, (shifts, expected)


@pytest.fixture(scope="module")
def corrected(tmp_path_factory, tiny_model_path):
    from inference.pipeline import correct_session
    from inference.plan import TargetTimes, plan_correction
    from inference.unroller import Unroller

    root = tmp_path_factory.mktemp("report")
    simulate_session(root / "scene.mcap", RIG, 0.1, truth_per_frame=3)
    calib = save(true_calibration(SimRig(RIG)), root / "calib.json")
    plan = plan_correction(root / "scene.mcap", calib, times=TargetTimes(count=3))
    report = correct_session(plan, Unroller.load(tiny_model_path), root / "corrected")
    return root, calib, report


def test_comparison_panels(corrected):
    from rig.comparison import comparison_frames, comparison_panel, write_comparison_video

    root, _, report = corrected
    items = list(comparison_frames(root / "scene.mcap", report))
    assert len(items) == report["gs_frames"] and all(i.truth is not None and i.rs.ndim == 3 for i in items)
    panel = comparison_panel(items[0], (8, 8, 48, 32))
    assert panel.dtype == np.uint8 and panel.shape[1] == 3 * 96 + 2 * 6 and panel.shape[0] > 3 * 64
    wrote = write_comparison_video(root / "scene.mcap", report, root / "cmp.mp4", still=root / "cmp.png",
                                   max_frames=4)
    codec, pix_fmt, width, height, frames = _probe(root / "cmp.mp4")
    assert (codec, pix_fmt, frames, wrote["frames"]) == ("h264", "yuv420p", 4, 4) and width % 2 == height % 2 == 0
    assert (root / "cmp.png").stat().st_size > 1000


def test_report_page_is_self_contained(corrected):
    from rig.report import build_report, file_digest

    root, calib, report = corrected
    written = build_report(root / "scene.mcap", calib, report, root / "page" / "index.html")
    page = (root / "page" / "index.html").read_text()
    sources = re.findall(r'(?:src|href)="([^"]*)"', page)
    assert sources and all(s.startswith("data:") for s in sources)  # nothing to fetch: opens from disk
    assert page.count("<video") == 2 and page.count("data:video/mp4;base64,") == 2
    for text in ("PSNR, corrected", "Scores per frame", "Calibration",
                 "Errors against the simulated rig's truth", "Provenance", file_digest(calib),
                 file_digest(root / "scene.mcap"), "line time"):
        assert text in page, text
    assert written["comparison_video"].endswith("comparison.mp4")
    # A colour scene's truth is stored in colour (rgb16): its column is plain truth, not luma.
    assert "RS input | corrected | truth" in page and "truth (luma)" not in page and "error maps" in page


def test_a_colour_scene_keeps_its_truth_in_colour(corrected):
    from drivers.session.reader import SessionReader

    root, _, report = corrected
    with SessionReader(root / "scene.mcap") as session:
        _, truth = next(iter(session.truth_images()))
    assert truth.shape[2] == 3 and truth.dtype == np.float32 and np.ptp(truth[..., 0] - truth[..., 2]) > 0.05
    assert all(np.isfinite(r["psnr_corrected"]) for r in report["per_frame"])  # scored on luma, as RS and GS


def test_comparison_panel_takes_colour_or_luma_truth():
    from rig.comparison import ComparisonFrame, comparison_panel, truth_label, truth_u8

    rng = np.random.default_rng(0)
    rs = rng.integers(0, 256, (64, 96, 3), np.uint8)
    colour = rng.random((64, 96, 3), np.float32)
    for truth, label in ((colour, "GS truth"), (colour @ LUMA_WEIGHTS, "GS truth (luma)")):
        item = ComparisonFrame(0, 0, 0.0, rs, rs, truth_u8(truth))
        assert truth_label(item) == label
        panel = comparison_panel(item, (8, 8, 48, 32))
        assert panel.shape[1] == 3 * 96 + 2 * 6 and panel.shape[0] > 3 * 64  # three columns, three rows
    assert truth_label(ComparisonFrame(0, 0, 0.0, rs, rs, None)) is None


def test_comparison_streams_the_truth():
    """The nearest truth image of each target, holding only the images around the current frame."""
    from rig.comparison import _NearestTruth

    held = []

    def images():
        for t in range(0, 100_000, 1000):  # an image every 1000 ns
            held.append(t)
            yield t, np.full((2, 2), t, np.float32)

    truth = _NearestTruth(images())
    for frame_start in range(0, 90_000, 10_000):
        truth.drop_before(frame_start)
        for target in (frame_start + 400, frame_start + 2600, frame_start + 5000):
            assert truth.nearest(target)[0, 0] == round(target / 1000) * 1000
        assert len(truth._held) <= 7  # the images of this frame's span, not the session's
    assert len(held) < 100  # read only as far as the last target needed


@pytest.mark.slow
@pytest.mark.browser
def test_report_page_in_headless_chromium(corrected, tmp_path):
    """The page in a real browser: no console errors, every video decodes frames, the screenshot is not blank."""
    playwright = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (the dev extra)")
    executable = shutil.which("chromium")
    if executable is None:  # installed by the set-up, never by a test
        pytest.skip("no chromium on PATH: install Debian's `chromium` (as root: make system-packages)")
    from rig.report import build_report

    root, calib, report = corrected
    page_path = build_report(root / "scene.mcap", calib, report, tmp_path / "index.html")["html"]
    errors, requests = [], []
    with playwright.sync_playwright() as p:
        browser = p.chromium.launch_persistent_context(tmp_path / "profile", executable_path=executable,
                                                       headless=True, args=CHROMIUM_FLAGS,
                                                       viewport={"width": 1280, "height": 1000})
        try:
            page = browser.new_page()
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on("request", lambda r: requests.append(r.url))
            page.goto(f"file://{page_path}")
            page.wait_for_function("""() => [...document.querySelectorAll('video')].every(v =>
                v.readyState >= 2 && v.duration > 0 && v.getVideoPlaybackQuality().totalVideoFrames > 0)""",
                                   timeout=30_000)
            videos = page.evaluate("""() => [...document.querySelectorAll('video')].map(v => ({duration: v.duration,
                frames: v.getVideoPlaybackQuality().totalVideoFrames, width: v.videoWidth, error: v.error}))""")
            shot = page.screenshot(path=str(tmp_path / "shot.png"), full_page=True)
        finally:
            browser.close()
    assert not errors, errors
    assert requests == [f"file://{page_path}"]  # the page alone: nothing else is fetched
    assert len(videos) == 2 and all(v["duration"] > 0 and v["frames"] > 0 and v["width"] > 0 and not v["error"]
                                    for v in videos), videos
    import cv2

    image = cv2.imdecode(np.frombuffer(shot, np.uint8), cv2.IMREAD_COLOR)
    assert image is not None and image.shape[0] > 1000 and image.std() > 20  # not blank
    assert len(np.unique(image.reshape(-1, 3)[::97], axis=0)) > 100  # pictures, not flat colour


def test_rerun_layout_puts_rs_events_and_gs_side_by_side(corrected, tmp_path):
    import rerun.chunk as rch

    from rig.viewer import session_to_rerun

    root, _, report = corrected
    session_to_rerun(root / "scene.mcap", tmp_path / "view.rrd", corrected=report["outputs"]["mcap"])
    reader = rch.RrdReader(str(tmp_path / "view.rrd"))
    assert reader.blueprints(), "the recording carries no blueprint"
    origins, timeline = set(), None
    for chunk in reader.stream(store=reader.blueprints()[0]).to_chunks():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name.endswith("space_origin"):
                origins.update(str(v[0] if isinstance(v, list) else v) for v in batch.column(name).to_pylist())
            if name.endswith("TimePanelBlueprint:timeline"):
                values = batch.column(name).to_pylist()
                timeline = str(values[0][0] if isinstance(values[0], list) else values[0])
    assert {"/rs", "/events", "/gs", "/truth"} <= {o if o.startswith("/") else "/" + o for o in origins}, origins
    assert timeline == "host_time"



def test_rig_correct_report_flag(corrected, tiny_model_path, tmp_path, capsys):
    from rig.cli import main

    root, calib, _ = corrected
    out = tmp_path / "out"
    assert main(["--quiet", "correct", str(root / "scene.mcap"), "--calib", str(calib), "--out", str(out), "--times",
                 "2", "--frames", "0:2", "--model", str(tiny_model_path), "--report"]) == 0
    printed = capsys.readouterr()
    assert "index.html" in printed.out and "correcting" not in printed.err  # --quiet: no progress bar
    page = (out / "index.html").read_text()
    assert page.count("data:video/mp4;base64,") == 2 and "Scores per frame" in page
    assert _probe(out / "comparison.mp4")[4] == 4  # 2 RS frames x 2 GS frames


def test_progress_bars_rate_eta_and_quiet(monkeypatch, capsys):
    from rig import progress

    monkeypatch.delenv("RIG_QUIET", raising=False)
    progress.set_quiet(False)
    bar = progress.bar(4, desc="working", unit="frame")
    bar.update(2)
    assert not bar.disable and "frame/s" in str(bar) and "<" in str(bar)  # rate, and the time left
    bar.close()
    progress.set_quiet(True)
    assert progress.bar(4, desc="working", unit="frame").disable
    progress.set_quiet(False)
    monkeypatch.setenv("RIG_QUIET", "1")
    assert progress.bar(4, desc="working", unit="frame").disable


def test_report_page_of_a_session_without_truth(corrected, tmp_path):
    """A session without truth images: RS | corrected and the zoom, no scores; still one self-contained file."""
    from rig.report import build_report

    root, calib, report = corrected
    simulate_session(tmp_path / "real.mcap", RIG, 0.1, truth_per_frame=0)  # same rig and seed: the same frames
    scores = ("psnr_rs", "psnr_corrected", "ssim_rs", "ssim_corrected")
    plain = {k: v for k, v in report.items() if k not in scores}
    plain["per_frame"] = [{k: v for k, v in r.items() if k not in scores} for r in report["per_frame"]]
    written = build_report(tmp_path / "real.mcap", calib, plain, tmp_path / "page" / "index.html")
    page = (tmp_path / "page" / "index.html").read_text()
    assert "Scores per frame" not in page and "PSNR" not in page  # (the rig is still simulated: its errors show)
    assert page.count("data:video/mp4;base64,") == 2
    width = _probe(written["comparison_video"])[2]
    assert width == 2 * 96 + 6  # two columns: RS input | corrected
    assert "error map" not in page and "| truth" not in page  # the captions name only what is shown
