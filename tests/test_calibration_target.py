"""`rig calibrate target`: the page in headless Chromium (the lit board decodes, the blink rate, the prompts, the
saved schedule, nothing fetched) and the command (the page it writes, one-line errors for rates it cannot show)."""

from __future__ import annotations

import base64
import json
import re
import shutil

import cv2
import numpy as np
import pytest

from calib.homography import BoardSpec
from rig.calibration_target import SCHEDULE_FORMAT, write_target_page
from rig.cli import main

BOARD = "charuco:9x6:DICT_4X4_50:0.75"
CHROMIUM_FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking",
                  "--disable-component-update", "--disable-sync"]
VIEWPORT = {"width": 960, "height": 540}
# The blinking run: 5 Hz is a whole 6 refreshes a half at 60 Hz, so only the page's own timing is measured.
RATE_HZ, POSES, HOLD_S, MOVE_S = 5.0, 2, 2.0, 0.5


def _wait(page, condition: str, timeout_s: float = 15.0) -> None:
    # A function, not a bare expression: the page's CSP forbids eval, which Playwright uses for expressions.
    page.wait_for_function(f"() => {{ const s = window.targetState; return {condition}; }}", timeout=timeout_s * 1000)


def _open(context, path, log: dict):
    page = context.new_page()
    page.on("console", lambda m: log["errors"].append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: log["errors"].append(str(e)))
    page.on("request", lambda r: log["requests"].append(r.url))
    page.goto(path.resolve().as_uri())
    return page


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict:
    """One browser, two runs of the page: a 5 Hz one to its end (schedule, prompts, download) and a 0.5 Hz one
    whose phases outlast a screenshot (one while the board is moved, one while it is lit)."""
    playwright = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (the dev extra)")
    executable = shutil.which("chromium")
    if executable is None:  # installed by the set-up, never by a test
        pytest.skip("no chromium on PATH: install Debian's `chromium` (as root: make system-packages)")
    root = tmp_path_factory.mktemp("target")
    blinking = write_target_page(root / "blinking.html", BOARD, (960, 540), RATE_HZ, POSES, HOLD_S, move_s=MOVE_S)
    # Half a second or so a screenshot: the slow page's phases last a second or two.
    slow = write_target_page(root / "slow.html", BOARD, (1920, 1080), 0.5, 1, 2.0, move_s=2.0)
    log = {"errors": [], "requests": []}
    out = {"log": log, "pages": [blinking.resolve().as_uri(), slow.resolve().as_uri()]}
    with playwright.sync_playwright() as p:
        context = p.chromium.launch_persistent_context(root / "profile", executable_path=executable, headless=True,
                                                       args=CHROMIUM_FLAGS, viewport=VIEWPORT, accept_downloads=True)
        try:
            page = _open(context, blinking, log)
            page.click("#start")
            prompts = []
            for condition in ("s.phase === 'move' && s.pose === 0", "s.phase === 'hold' && s.pose === 0",
                              "s.phase === 'move' && s.pose === 1", "s.phase === 'hold' && s.pose === 1"):
                _wait(page, condition)
                prompts.append(page.text_content("#prompt"))
            _wait(page, "s.stage === 'done'")
            out["prompts"] = prompts
            out["schedule"] = page.evaluate("() => window.blinkSchedule")
            out["state"] = page.evaluate("() => window.targetState")
            with page.expect_download() as download:
                page.click("#save")
            out["saved"] = json.loads(download.value.path().read_text())
            page.close()

            page = _open(context, slow, log)
            page.click("#start")
            _wait(page, "s.phase === 'move'")
            out["moving"] = page.screenshot()
            out["moving_after"] = page.evaluate("() => window.targetState.phase")
            _wait(page, "s.lit")
            out["lit"] = page.screenshot()
            out["lit_prompt"] = page.text_content("#prompt")
            out["lit_after"] = page.evaluate("() => window.targetState.lit")  # still lit: the shot is of a lit frame
        finally:
            context.close()
    return out


def _detect(png: bytes):
    """Charuco corner ids and marker ids the project's board detector finds in a screenshot."""
    gray = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE)
    board = BoardSpec.parse(BOARD).board()
    _, ids, _, marker_ids = cv2.aruco.CharucoDetector(board).detectBoard(gray)
    return _ids(ids), _ids(marker_ids), board


def _ids(found) -> set[int]:
    return set() if found is None else set(found.ravel().tolist())


@pytest.mark.slow
@pytest.mark.browser
def test_lit_page_shows_the_whole_board(runs):
    """A screenshot while lit, prompt and all, decodes as the board: every ChArUco corner and marker id."""
    corner_ids, marker_ids, board = _detect(runs["lit"])
    assert runs["lit_after"]
    assert corner_ids == set(range(len(board.getChessboardCorners())))
    assert marker_ids == set(board.getIds().ravel().tolist())
    assert "hold still" in runs["lit_prompt"]


@pytest.mark.slow
@pytest.mark.browser
def test_board_is_hidden_while_it_is_moved(runs):
    """While the board is carried to its next pose the screen shows the prompt, not the board: no views then."""
    corner_ids, marker_ids, _ = _detect(runs["moving"])
    assert runs["moving_after"] == "move"
    assert not corner_ids and not marker_ids


@pytest.mark.slow
@pytest.mark.browser
def test_blink_rate_is_the_requested_one_within_a_refresh(runs):
    """The mean period between rising switches of each hold is 1 / rate within one refresh interval."""
    schedule, refresh_ms = runs["schedule"], runs["state"]["refreshMs"]
    assert 5 < refresh_ms < 50  # headless Chromium's rAF runs at about 60 Hz
    periods = []
    for pose in range(POSES):
        rising = [e["t_ms"] for k, e in enumerate(schedule) if e["pose"] == pose and e["phase"] == "hold"
                  and e["lit"] and not schedule[k - 1]["lit"]]
        assert len(rising) == round(HOLD_S * RATE_HZ)  # each hold: its blinks, each a rise then a fall
        periods += np.diff(rising).tolist()
    assert abs(np.mean(periods) - 1000 / RATE_HZ) <= refresh_ms, (np.mean(periods), refresh_ms)


@pytest.mark.slow
@pytest.mark.browser
def test_phases_last_whole_refreshes(runs):
    """Every lit and dark half is a whole number of refreshes (at least one), near the nominal half period."""
    schedule, state = runs["schedule"], runs["state"]
    halves = np.diff([e["t_ms"] for e in schedule if e["phase"] in ("hold", "done")]) / state["refreshMs"]
    holds = halves[np.abs(halves) < 3 * state["halfRefreshes"]]  # not across a move
    assert state["halfRefreshes"] == round(1000 / (2 * RATE_HZ) / state["refreshMs"])
    assert np.median(np.abs(holds - np.round(holds))) < 0.1
    assert np.all(np.round(holds) >= 1)
    # Off the grid by a refresh at most, so a half is within 2 of the nominal: but for a frame dropped under load.
    assert np.mean(np.abs(holds - state["halfRefreshes"]) <= 2.5) >= 0.9


@pytest.mark.slow
@pytest.mark.browser
def test_prompts_advance_through_the_poses(runs):
    """Each pose: a move prompt naming it, then hold still; the schedule's pose index goes 0, then 1."""
    move0, hold0, move1, hold1 = runs["prompts"]
    assert len(set(runs["prompts"])) == 4
    assert "centre" in move0 and "move" in move0 and "centre" in hold0 and "hold still" in hold0
    assert "top-left" in move1 and "move" in move1 and "hold still" in hold1
    poses = [e["pose"] for e in runs["schedule"]]
    assert poses == sorted(poses) and poses[0] == 0 and poses[-1] == POSES - 1
    phases = [(e["pose"], e["phase"]) for e in runs["schedule"]]
    assert phases.index((1, "move")) > phases.index((0, "hold")) and phases[-1][1] == "done"
    assert all(not e["lit"] for e in runs["schedule"] if e["phase"] != "hold")  # no blinks while moving


@pytest.mark.slow
@pytest.mark.browser
def test_saved_schedule_is_the_logged_one(runs):
    """"save schedule" downloads the documented JSON, whose switches are `window.blinkSchedule`."""
    saved = runs["saved"]
    assert saved["format"] == SCHEDULE_FORMAT and saved["board"] == BOARD and saved["size"] == [960, 540]
    assert saved["rate_hz"] == RATE_HZ and saved["hold_s"] == HOLD_S and saved["move_s"] == MOVE_S
    assert saved["poses"] == ["centre", "top-left"]
    assert saved["refresh_ms"] == runs["state"]["refreshMs"] and saved["time_origin_ms"] > 1e12
    assert saved["switches"] == runs["schedule"]
    assert all(set(e) == {"t_ms", "date_ms", "lit", "pose", "phase"} for e in saved["switches"])
    assert all(e["date_ms"] > 1e12 for e in saved["switches"])


@pytest.mark.slow
@pytest.mark.browser
def test_no_console_errors_and_nothing_fetched(runs):
    log = runs["log"]
    assert not log["errors"], log["errors"]
    assert [url for url in log["requests"] if not url.startswith("blob:")] == runs["pages"]


def test_command_writes_a_self_contained_page_with_the_board(tmp_path, capsys):
    """The default page: one file, nothing external, the board image `rig calibrate board` writes."""
    path = tmp_path / "target.html"
    assert main(["calibrate", "target", "--out", str(path)]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1 and str(path) in out
    page = path.read_text()
    assert not re.search(r"(src|href)=\"(?!data:)", page) and "http://" not in page and "https://" not in page
    uris = re.findall(r"data:image/png;base64,([A-Za-z0-9+/=]+)", page)
    assert len(uris) == 1
    image = cv2.imdecode(np.frombuffer(base64.b64decode(uris[0]), np.uint8), cv2.IMREAD_GRAYSCALE)
    assert np.array_equal(image, BoardSpec.parse(BOARD).image((1920, 1080)))


@pytest.mark.parametrize("rate", ["0", "-2", "31", "nan"])
def test_a_rate_the_display_cannot_show_is_one_line(tmp_path, capsys, rate):
    path = tmp_path / "target.html"
    assert main(["calibrate", "target", "--out", str(path), "--rate", rate]) == 1
    err = capsys.readouterr().err
    assert err.startswith("rig: error: blink rate") and err.count("\n") == 1
    assert not path.exists()


def test_a_rate_calibration_cannot_use_warns(tmp_path):
    with pytest.warns(UserWarning, match="RS frames"):
        write_target_page(tmp_path / "fast.html", BOARD, (640, 360), 10.0, 1, 1.0)
