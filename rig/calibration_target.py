"""A calibration target page: the ChArUco board blinking against black, with pose prompts, in one HTML file.

    write_target_page("target.html", "charuco:9x6:DICT_4X4_50:0.75", (1920, 1080), rate_hz=4, poses=7, hold_s=1.5)

Open the page in a browser on the monitor the cameras see, press "start" (full screen where the browser
allows it) and follow the prompts. For each pose the screen goes black and says where to move the board
("move", `move_s`), then "hold still" while the board blinks (`hold_s`). Everything is in the file: the
board as a PNG data URI (`BoardSpec.image`, the image `rig calibrate board` writes), inline CSS and script,
the system's own font; nothing is fetched (its Content-Security-Policy forbids it).

Timing. The page takes the display's refresh interval from its first 30 requestAnimationFrame intervals
(the mean of those near their median) and switches only in rAF callbacks, so every phase lasts whole
refreshes: a blink's lit and dark halves nominally round(1 / (2 rate) / refresh) refreshes each (at least 1),
counted from the start of each move or hold, so that a late frame delays one switch and not the rest. Each
switch is moved by -1, 0 or +1 refresh from that regular grid (a golden-ratio sequence, where a half lasts 4
refreshes or more): a blink locked to the refresh, and so to a camera whose frame period is a multiple of it,
would put every edge at the same phase of the frames, and the sync without a trigger wire needs edges inside
readouts (the simulator's calibration scene blinks irregularly for that reason). The mean rate stays the
nominal one. A hold starts with one dark half (the board settles after the move) and ends dark, so each of
its max(1, round(hold_s * rate)) blinks is a rising and then a falling switch of the same still pose.

Moving. While the board is carried to its next pose the screen is black but for the prompt. Calibration
takes a board view from each rising burst of events and the next falling one, and pairs it with the RS
frames exposed between them: blinks in motion would give views smeared over several positions. A board
shown dimmed while it moves would still fill the events with its edges, and `calib.light_steps` finds blinks
as bursts above a share of the busy ones, which such motion would raise. Black keeps the moves quiet.

The schedule. Every phase change is appended to `window.blinkSchedule`; "save schedule" (or the key s)
downloads it through a Blob URL, with what produced it, as JSON:

    {"format": "rig-calibration-target/1",
     "board": "charuco:9x6:DICT_4X4_50:0.75", "size": [1920, 1080],
     "rate_hz": 4.0, "hold_s": 1.5, "move_s": 3.0,
     "poses": ["centre", "top-left", ...],
     "refresh_ms": 16.667, "half_period_refreshes": 8,
     "time_origin_ms": 1718000000000.125,
     "user_agent": "...",
     "switches": [{"t_ms": 1234.567, "date_ms": 1718000001235, "lit": true, "pose": 0, "phase": "hold"}, ...]}

`refresh_ms` and `half_period_refreshes` are what the page measured and used on the display that showed
it. `switches` is `window.blinkSchedule`, in order, one entry per phase: `t_ms` is on the performance.now()
clock (the rAF timestamp of the frame the change is drawn in; the monitor shows it about a refresh later,
and an LCD takes up to another to scan it top to bottom), `time_origin_ms + t_ms` the same instant as epoch
ms, and `date_ms` is Date.now() then (whole ms, the wall clock to line the entries up with a session's host
times, as well as the two hosts' clocks agree). `lit` is whether the board shows from then on, `pose` the
index into `poses`, and `phase` "move" (board hidden while it is moved: no views to take), "hold" (held
still: the blinks) or "done" (the end). A light switch is an entry whose `lit` differs from the one before.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
import warnings
from pathlib import Path

from drivers.errors import RigError

__all__ = ["DEFAULT_HOLD_S", "DEFAULT_MOVE_S", "DEFAULT_POSES", "DEFAULT_RATE_HZ", "MAX_RATE_HZ", "SCHEDULE_FORMAT",
           "USEFUL_RATE_HZ", "pose_prompts", "render_target_page", "write_target_page"]

# 4 Hz, as the simulator's calibration scene (whose sessions the calibration's figures come from). A lit half
# (8 refreshes at 60 Hz, 133 ms: 3.75 Hz) holds about two whole RS frames at 20 fps once the monitor's scan
# (up to 17 ms) is over, and calibration only takes frames exposed entirely while the whole board is lit;
# slower blinks give fewer views and light steps per pose, and same-polarity bursts under 50 ms apart would
# be taken for an LED's (calib.light_steps).
DEFAULT_RATE_HZ = 4.0
DEFAULT_POSES = 7  # the centre, the four corners, tilted both ways: the whole field, and some perspective
DEFAULT_HOLD_S = 1.5  # one to two seconds a pose (README): six blinks at 4 Hz
DEFAULT_MOVE_S = 3.0  # time to carry the monitor (or turn the rig) to the next pose
MAX_RATE_HZ = 30.0  # one refresh lit and one dark on a 60 Hz display: the fastest blink it can show
USEFUL_RATE_HZ = 5.0  # above this a lit half holds no whole RS frame at common frame rates (README: 2 to 5 Hz)
SCHEDULE_FORMAT = "rig-calibration-target/1"

# Each prompt: name, where the board goes, and a little map of the view: the board's box as (left, top,
# width, height) fractions of the view and its turn in degrees about the vertical and horizontal axes.
_POSES = (
    ("centre", "in the middle of the cameras' view, filling most of it", (0.2, 0.2, 0.6, 0.6), 0, 0),
    ("top-left", "into the top-left corner of the cameras' view", (0.03, 0.03, 0.55, 0.55), 0, 0),
    ("top-right", "into the top-right corner of the cameras' view", (0.42, 0.03, 0.55, 0.55), 0, 0),
    ("bottom-right", "into the bottom-right corner of the cameras' view", (0.42, 0.42, 0.55, 0.55), 0, 0),
    ("bottom-left", "into the bottom-left corner of the cameras' view", (0.03, 0.42, 0.55, 0.55), 0, 0),
    ("tilted left", "in the middle, its left edge turned about 20° away from the cameras", (0.2, 0.2, 0.6, 0.6),
     -20, 0),
    ("tilted right", "in the middle, its right edge turned about 20° away from the cameras", (0.2, 0.2, 0.6, 0.6),
     20, 0),
    ("top edge", "along the top edge of the cameras' view", (0.2, 0.03, 0.6, 0.5), 0, 0),
    ("bottom edge", "along the bottom edge of the cameras' view", (0.2, 0.47, 0.6, 0.5), 0, 0),
    ("left edge", "along the left edge of the cameras' view", (0.03, 0.2, 0.5, 0.6), 0, 0),
    ("right edge", "along the right edge of the cameras' view", (0.47, 0.2, 0.5, 0.6), 0, 0),
    ("tilted forward", "in the middle, its top edge turned about 20° towards the cameras", (0.2, 0.2, 0.6, 0.6),
     0, 20),
    ("tilted back", "in the middle, its top edge turned about 20° away from the cameras", (0.2, 0.2, 0.6, 0.6),
     0, -20),
)


def pose_prompts(poses: int) -> list[dict]:
    """The first `poses` prompts, going round the list again (numbered passes) when more are asked for."""
    prompts = []
    for k in range(poses):
        name, where, box, turn_y, turn_x = _POSES[k % len(_POSES)]
        rounds = k // len(_POSES)
        prompts.append({"name": f"{name} ({rounds + 1})" if rounds else name, "where": where, "box": box,
                        "turn": [turn_y, turn_x]})
    return prompts


def _check_timing(rate_hz: float, poses: int, hold_s: float, move_s: float) -> None:
    """One-line errors for a schedule the display cannot show or calibration cannot use (NaN fails each test)."""
    if not rate_hz > 0:
        raise RigError(f"blink rate {rate_hz:g} Hz: must be above 0 (calibration wants 2 to {USEFUL_RATE_HZ:g} Hz)")
    if not rate_hz <= MAX_RATE_HZ:
        raise RigError(f"blink rate {rate_hz:g} Hz: a 60 Hz display shows at most {MAX_RATE_HZ:g} (one refresh lit, "
                       f"one dark); calibration wants 2 to {USEFUL_RATE_HZ:g} Hz")
    if poses < 1:
        raise RigError(f"{poses} poses: at least one is needed")
    if not (hold_s > 0 and math.isfinite(hold_s)):
        raise RigError(f"hold {hold_s:g} s: must be a positive number of seconds")
    if not (move_s >= 0 and math.isfinite(move_s)):
        raise RigError(f"move {move_s:g} s: must be zero or a positive number of seconds")
    if rate_hz > USEFUL_RATE_HZ:
        warnings.warn(f"blink rate {rate_hz:g} Hz: the board is lit {500 / rate_hz:.0f} ms a blink, and calibration "
                      "only uses RS frames exposed wholly within one after the monitor's scan: few or none fit "
                      f"(2 to {USEFUL_RATE_HZ:g} Hz suits it)", stacklevel=3)


def _board_png_uri(board_spec: str, size: tuple[int, int]) -> str:
    """The board image `rig calibrate board` writes, as a PNG data URI."""
    import cv2

    from calib.homography import BoardSpec

    ok, png = cv2.imencode(".png", BoardSpec.parse(board_spec).image(size))
    if not ok:
        raise RigError(f"board {board_spec!r} at {size[0]}x{size[1]}: cannot encode the image as PNG")
    return "data:image/png;base64," + base64.b64encode(png.tobytes()).decode("ascii")


def render_target_page(board_spec: str, size: tuple[int, int], rate_hz: float, poses: int, hold_s: float, *,
                       move_s: float = DEFAULT_MOVE_S) -> str:
    """The page's HTML (see the module docstring); raises `RigError` for timings it cannot show."""
    _check_timing(rate_hz, poses, hold_s, move_s)
    config = {"format": SCHEDULE_FORMAT, "board": board_spec, "size": list(size), "rate_hz": float(rate_hz),
              "hold_s": float(hold_s), "move_s": float(move_s), "poses": pose_prompts(poses)}
    # Inside <script>, "</" could end the element early; "<\/" is the same string to JavaScript.
    script_config = json.dumps(config, ensure_ascii=False).replace("</", "<\\/")
    return (_PAGE.replace("__TITLE__", html.escape(board_spec))
            .replace("__CONFIG__", script_config)
            .replace("__BOARD_URI__", _board_png_uri(board_spec, size)))


def write_target_page(out: str | os.PathLike, board_spec: str, size: tuple[int, int], rate_hz: float, poses: int,
                      hold_s: float, *, move_s: float = DEFAULT_MOVE_S) -> Path:
    """Write the self-contained target page to `out` and return its path."""
    out = Path(out)
    page = render_target_page(board_spec, size, rate_hz, poses, hold_s, move_s=move_s)
    try:
        out.write_text(page, encoding="utf-8")
    except OSError as error:
        raise RigError(f"{out}: cannot write the page ({error.strerror or error})") from None
    return out


# Placeholders: __TITLE__ (HTML-escaped), __CONFIG__ (JSON), __BOARD_URI__ (the PNG data URI).
_PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta http-equiv="Content-Security-Policy"
      content="default-src 'none'; img-src data:; style-src 'unsafe-inline'; script-src 'unsafe-inline'">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>calibration target: __TITLE__</title>
<style>
html, body { margin: 0; height: 100%; overflow: hidden; background: #000; color: #999;
             font-family: system-ui, sans-serif; }
body { display: flex; flex-direction: column; }
body.running, body.running button { cursor: none; }  /* no pointer over the board */
#field { flex: 1; position: relative; min-height: 0; }
/* The board fills the field above the bar, whole; it shows only while lit. */
#board { position: absolute; inset: 0; width: 100%; height: 100%; object-fit: contain; visibility: hidden; }
body.lit #board { visibility: visible; }
#guide { position: absolute; inset: 0; display: flex; flex-direction: column; align-items: center;
         justify-content: center; gap: 2.5vh; padding: 0 8vw; text-align: center; color: #bbb; font-size: 3.2vh; }
#headline { font-size: 6vh; color: #ddd; }
#map { position: relative; width: 40vh; height: 22.5vh; border: 2px solid #666; perspective: 60vh; }
#spot { position: absolute; box-sizing: border-box; border: 2px solid #aaa; background: #333; }
/* The bar never blinks: dim text on black, below the board, so it does not touch the board's squares. */
#bar { flex: 0 0 auto; height: max(44px, 7vh); box-sizing: border-box; padding: 0 2vw; display: flex;
       align-items: center; justify-content: space-between; gap: 2vw; font-size: max(16px, 3vh); color: #888; }
#prompt { white-space: nowrap; overflow: hidden; text-overflow: ellipsis; }
button { font: inherit; font-size: max(14px, 2.4vh); color: #ccc; background: #1a1a1a; border: 1px solid #555;
         padding: 0.25em 1em; cursor: pointer; }
#start { font-size: 4vh; padding: 0.3em 2em; }
.off { display: none !important; }
</style></head>
<body>
<div id="field">
  <img id="board" alt="the ChArUco board" src="__BOARD_URI__">
  <div id="guide">
    <div id="headline">calibration target</div>
    <div id="detail"></div>
    <div id="map" class="off"><div id="spot"></div></div>
    <button id="start" type="button">start</button>
  </div>
</div>
<div id="bar"><span id="prompt">press start</span>
  <span><span id="count"></span> <button id="save" type="button">save schedule</button></span></div>
<script>
"use strict";
const CONFIG = __CONFIG__;
const MEASURE_INTERVALS = 30;  // rAF intervals that give the refresh interval
const GOLDEN = (Math.sqrt(5) - 1) / 2;  // spreads the switch offsets evenly over -1, 0, +1 refresh

const schedule = [];
window.blinkSchedule = schedule;
// Where the page is (stage: intro, measure, run, done), for a person debugging it and for tests.
const state = {stage: "intro", phase: "intro", pose: -1, lit: false, refreshMs: null, halfRefreshes: null};
window.targetState = state;

const $ = (id) => document.getElementById(id);
let plan = [], step = -1, stageStart = 0, stageEnd = 0;
const stamps = [];

function median(values) {
  const sorted = [...values].sort((a, b) => a - b);
  const mid = sorted.length >> 1;
  return sorted.length % 2 ? sorted[mid] : (sorted[mid - 1] + sorted[mid]) / 2;
}

// The mean of the intervals near their median: a stalled or doubled frame does not count, and the mean undoes
// the browser's coarse timer (0.1 ms steps: 16.7, 16.6, 16.7, ... at 60 Hz).
function refreshInterval(intervals) {
  const typical = median(intervals);
  const near = intervals.filter((d) => Math.abs(d - typical) < 0.25 * typical);
  return near.reduce((sum, d) => sum + d, 0) / near.length;
}

// Every phase, ending `end` refreshes after its stage began: per pose a move (board hidden), then a hold (a dark
// settle, then the blinks). Counted from the stage's start, a late frame delays one switch, not all that follow.
function buildPlan(refreshMs) {
  const half = Math.max(1, Math.round(1000 / (2 * CONFIG.rate_hz) / refreshMs));
  const blinks = Math.max(1, Math.round(CONFIG.hold_s * CONFIG.rate_hz));
  const move = Math.max(1, Math.round(CONFIG.move_s * 1000 / refreshMs));
  const jitter = half >= 4 ? 1 : 0;  // keeps every half at 2 refreshes or more
  const phases = [];
  let switches = 0;
  CONFIG.poses.forEach((_, pose) => {
    phases.push({phase: "move", lit: false, pose, end: move});
    // Switch j of the hold comes j halves after its start, give or take a refresh; the hold ends on the grid.
    for (let j = 1; j <= 2 * blinks + 1; j++) {
      const offset = j <= 2 * blinks ? jitter * (Math.floor(((++switches * GOLDEN) % 1) * 3) - 1) : 0;
      phases.push({phase: "hold", lit: j % 2 === 0, pose, end: j * half + offset});
    }
  });
  phases.push({phase: "done", lit: false, pose: CONFIG.poses.length - 1, end: Infinity});
  return {phases, half};
}

function poseTitle(pose) {
  return `pose ${pose + 1} of ${CONFIG.poses.length}: ${CONFIG.poses[pose].name}`;
}

function showMove(pose) {
  const prompt = CONFIG.poses[pose];
  $("guide").classList.remove("off");
  $("headline").textContent = poseTitle(pose);
  $("detail").textContent = `Move the board ${prompt.where}; the screen stays dark until you hold still.`;
  const [left, top, width, height] = prompt.box;
  Object.assign($("spot").style, {left: `${100 * left}%`, top: `${100 * top}%`, width: `${100 * width}%`,
    height: `${100 * height}%`, transform: `rotateY(${prompt.turn[0]}deg) rotateX(${prompt.turn[1]}deg)`});
  $("map").classList.remove("off");
  $("prompt").textContent = `${poseTitle(pose)} \u2014 move the board there`;
}

function showHold(pose) {
  $("guide").classList.add("off");  // nothing over the board while it blinks
  $("prompt").textContent = `${poseTitle(pose)} \u2014 hold still`;
}

function showDone() {
  document.body.classList.remove("running");
  $("guide").classList.remove("off");
  $("map").classList.add("off");
  $("headline").textContent = "done";
  $("detail").textContent = `${CONFIG.poses.length} poses shown. Stop the recording, and save the schedule ` +
    "(the button below, or the key s) to keep it beside the session.";
  $("prompt").textContent = "done";
  $("count").textContent = "";
}

// Whole seconds, changed at most once a second: the bar stays nearly still for the cameras.
function showCount(ts) {
  const text = `${Math.max(0, Math.ceil((stageEnd - ts) / 1000))} s`;
  if ($("count").textContent !== text) $("count").textContent = text;
}

function enter(index, ts) {
  const previous = plan[step];
  step = index;
  const p = plan[index];
  Object.assign(state, {phase: p.phase, pose: p.pose, lit: p.lit});
  document.body.classList.toggle("lit", p.lit);
  schedule.push({t_ms: ts, date_ms: Date.now(), lit: p.lit, pose: p.pose, phase: p.phase});
  if (p.phase === "done") {
    state.stage = "done";
    showDone();
  } else if (p.phase === "move" || previous.phase === "move") {
    stageStart = ts;
    let last = index;
    while (plan[last + 1].phase === p.phase && plan[last + 1].pose === p.pose) last++;
    stageEnd = ts + plan[last].end * state.refreshMs;
    if (p.phase === "move") showMove(p.pose); else showHold(p.pose);
  }
}

function frame(ts) {
  if (state.stage === "measure") {
    stamps.push(ts);
    if (stamps.length > MEASURE_INTERVALS) {
      state.refreshMs = refreshInterval(stamps.slice(1).map((t, k) => t - stamps[k]));
      const built = buildPlan(state.refreshMs);
      plan = built.phases;
      state.halfRefreshes = built.half;
      state.stage = "run";
      enter(0, ts);
    }
  } else if (state.stage === "run") {
    // The frame `end` intervals after the stage began is the next phase's first (half an interval of slack);
    // after a stall (a hidden tab) the phases that are over are skipped, not flashed one a frame.
    const current = plan[step];
    let next = step;
    while (plan[next].phase === current.phase && plan[next].pose === current.pose
           && ts - stageStart >= (plan[next].end - 0.5) * state.refreshMs) next++;
    if (next > step) enter(next, ts);
    if (state.stage === "run") showCount(ts);
  }
  if (state.stage !== "done") requestAnimationFrame(frame);
}

function start() {
  if (state.stage !== "intro") return;
  // Refused without a user gesture, in an iframe or headless: the page then runs in the window as it is.
  const root = document.documentElement;
  if (root.requestFullscreen) root.requestFullscreen().catch(() => {});
  if (navigator.wakeLock) navigator.wakeLock.request("screen").catch(() => {});  // no screen saver mid-run
  state.stage = "measure";
  document.body.classList.add("running");
  $("start").classList.add("off");
  $("headline").textContent = "measuring the display's refresh\u2026";
  $("detail").textContent = "";
  $("prompt").textContent = "measuring";
  requestAnimationFrame(frame);
}

function saveSchedule() {
  const record = {format: CONFIG.format, board: CONFIG.board, size: CONFIG.size, rate_hz: CONFIG.rate_hz,
    hold_s: CONFIG.hold_s, move_s: CONFIG.move_s, poses: CONFIG.poses.map((p) => p.name),
    refresh_ms: state.refreshMs, half_period_refreshes: state.halfRefreshes,
    time_origin_ms: performance.timeOrigin, user_agent: navigator.userAgent, switches: schedule};
  const url = URL.createObjectURL(new Blob([JSON.stringify(record, null, 1)], {type: "application/json"}));
  const link = document.createElement("a");
  link.href = url;
  link.download = "blink_schedule.json";
  document.body.append(link);
  link.click();
  link.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10000);
}

$("detail").textContent = `Show this page full screen on the monitor both cameras see, and start recording. ` +
  `For each of ${CONFIG.poses.length} poses, move the board where the prompt says while the screen is dark, ` +
  `then hold it still for ${CONFIG.hold_s} s while it blinks at ${CONFIG.rate_hz} Hz. Esc leaves full screen.`;
$("start").addEventListener("click", start);
$("save").addEventListener("click", saveSchedule);
document.addEventListener("keydown", (event) => { if (event.key === "s") saveSchedule(); });
</script>
</body></html>
"""
