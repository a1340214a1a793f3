"""Where `rig view` sends its recording: an .rrd file, a rerun viewer at an address, or one spawned here.

Checked before the session is read: without a display the spawned viewer hangs (winit finds no window
system), without its executable rerun raises, and an unreachable address only logs gRPC errors. Each of
those is one line here that says what to do instead (`--rrd FILE`, `--connect`, or install / open a viewer).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlsplit

from drivers.errors import RigError, first_line

__all__ = ["DEFAULT_PORT", "ViewerTarget", "viewer_target"]

DEFAULT_PORT = 9876  # rerun's own default
_START_S = 20.0  # how long a viewer started here may take to listen
# How a command names the two alternatives in its advice (`rig record --view` spells them its own way).
RRD_OPTION, CONNECT_OPTION = "--rrd FILE", "--connect HOST:PORT"


def _instead(rrd_option: str = RRD_OPTION) -> str:
    return f"write a recording with {rrd_option} and open it with `rerun FILE` where there is a screen"


@dataclass
class ViewerTarget:
    """One of: `rrd` (a file), `url` (a running viewer), or neither (start a viewer here with `executable`)."""

    rrd: Path | None = None
    url: str | None = None
    executable: str | None = None
    rrd_option: str = RRD_OPTION  # named in the advice of the errors that come after the target was chosen
    process: subprocess.Popen | None = field(default=None, repr=False)  # the viewer started here, if any

    def describe(self) -> str:
        return f"to {self.rrd}" if self.rrd else f"to the rerun viewer at {self.url}" if self.url else \
            "to the rerun viewer"

    def attach(self, rec, layout) -> None:
        """Point the recording stream `rec` at this target, with `layout` as its default blueprint."""
        if self.rrd is not None:
            rec.save(str(self.rrd), default_blueprint=layout)
            return
        if self.url is not None:
            rec.connect_grpc(self.url, default_blueprint=layout)
            return
        if not _listening("127.0.0.1", DEFAULT_PORT):  # a viewer already open here is reused, as rerun does
            self.process = _start_viewer(self.executable, _instead(self.rrd_option))
        rec.connect_grpc(default_blueprint=layout)  # rerun's own default URL: 127.0.0.1 at DEFAULT_PORT

    def finish(self, rec) -> None:
        """Send what is still queued and close; a viewer lost on the way is one line, not rerun's traceback."""
        try:
            rec.flush()
        except RuntimeError as error:  # rerun's gRPC sink: "unable to connect for 8s"
            if self.process is not None and self.process.poll() is not None:
                raise RigError(f"the rerun viewer started here exited (exit {self.process.returncode}) before it "
                               "showed anything: it could not open its window (a display it can use, and a "
                               f"GPU or driver with what it needs?); {_instead(self.rrd_option)}") from None
            raise RigError(f"lost the rerun viewer ({first_line(error, 120)}); {_instead(self.rrd_option)}") from None
        finally:
            rec.disconnect()


def viewer_target(rrd: str | os.PathLike | None = None, connect: str | None = None, *,
                  rrd_option: str = RRD_OPTION, connect_option: str = CONNECT_OPTION) -> ViewerTarget:
    """The target for `--rrd FILE` / `--connect ADDRESS` / neither (spawn), checked now.

    Raises:
        RigError: no display or no viewer executable to spawn, or nothing listening at ADDRESS; its advice
            names the alternatives as `rrd_option` and `connect_option` (the calling command's options).
    """
    instead = _instead(rrd_option)
    if rrd is not None:
        parent = Path(rrd).resolve().parent
        if not parent.is_dir():
            raise RigError(f"{rrd}: no folder {parent} to write the recording in")
        return ViewerTarget(rrd=Path(rrd))
    if connect is not None:
        host, port, url = _parse_address(connect)
        _require_listening(host, port, connect, instead)
        _quiet_rerun()
        return ViewerTarget(url=url, rrd_option=rrd_option)
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise RigError("no display to open the rerun viewer on (DISPLAY and WAYLAND_DISPLAY are unset); "
                       f"{instead}, or give {connect_option} of a viewer running elsewhere")
    executable = _viewer_executable()
    if executable is None:
        raise RigError("no rerun viewer executable (`rerun`, installed with rerun-sdk) next to this Python or on "
                       f"PATH; reinstall rerun-sdk, or {instead}")
    _quiet_rerun()
    return ViewerTarget(executable=executable, rrd_option=rrd_option)


def _quiet_rerun() -> None:
    """The SDK's own log lines (read from RUST_LOG when rerun is imported) would bury our one-line errors."""
    os.environ.setdefault("RUST_LOG", "off")


def _viewer_executable() -> str | None:
    """The venv's own `rerun` first (the README runs .venv/bin/rig without activating the venv), then PATH."""
    beside = Path(sys.executable).parent / ("rerun.exe" if os.name == "nt" else "rerun")
    return str(beside) if beside.is_file() else shutil.which("rerun")


def _parse_address(text: str) -> tuple[str, int, str]:
    """HOST:PORT, HOST (default port) or a rerun URL (rerun+http://HOST:PORT/proxy) -> host, port, gRPC URL."""
    parts = urlsplit(text if "://" in text else f"rerun+http://{text}")
    try:
        host, port = parts.hostname, parts.port or DEFAULT_PORT
    except ValueError:
        host = None
    if not host:
        raise RigError(f"--connect {text!r}: expected HOST:PORT or rerun+http://HOST:PORT/proxy")
    return host, port, text if "://" in text else _grpc_url(host, port)


def _grpc_url(host: str, port: int) -> str:
    return f"rerun+http://{host}:{port}/proxy"


def _listening(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=3.0):
            return True
    except OSError:
        return False


def _require_listening(host: str, port: int, address: str, instead: str) -> None:
    if not _listening(host, port):
        raise RigError(f"cannot reach a rerun viewer at {address}; start one there with `rerun`, or {instead}")


def _start_viewer(executable: str, instead: str) -> subprocess.Popen:
    """Start the viewer as rerun's own spawn does, but quiet, and wait until it listens or exits.

    Its log lines would bury our one-line error, and a viewer that cannot open a window exits at once.
    """
    command = [executable, "--port", str(DEFAULT_PORT), "--expect-data-soon"]
    try:
        process = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL, start_new_session=True,  # outlives `rig view`
                                   env={**os.environ, "RERUN_APP_ONLY": "true"})
    except OSError as error:
        raise RigError(f"cannot start the rerun viewer {executable} ({error.strerror}); {instead}") from None
    deadline = time.monotonic() + _START_S
    while not _listening("127.0.0.1", DEFAULT_PORT):
        if process.poll() is not None:
            display = os.environ.get("WAYLAND_DISPLAY") or os.environ.get("DISPLAY")
            raise RigError(f"the rerun viewer exited at once (exit {process.returncode}): can it open a window on "
                           f"display {display!r}? {instead[0].upper()}{instead[1:]}")
        if time.monotonic() > deadline:
            process.terminate()
            raise RigError(f"the rerun viewer did not listen on port {DEFAULT_PORT} within {_START_S:.0f} s; "
                           f"{instead}")
        time.sleep(0.1)
    return process

