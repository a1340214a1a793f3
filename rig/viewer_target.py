"""Where `rig view` sends its recording: an .rrd file, a rerun viewer at an address, or one spawned here.

Checked before the session is read: without a display the spawned viewer hangs (winit finds no window
system), without its executable rerun raises, and an unreachable address only logs gRPC errors. Each of
those is one line here that says what to do instead (`--rrd FILE`, `--connect`, or install / open a viewer).
"""

from __future__ import annotations

import os
import shutil
import socket
import sys
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

from drivers.errors import RigError

__all__ = ["DEFAULT_PORT", "ViewerTarget", "viewer_target"]

DEFAULT_PORT = 9876  # rerun's own default
_INSTEAD = "write a recording with --rrd FILE and open it with `rerun FILE` where there is a screen"


@dataclass(frozen=True)
class ViewerTarget:
    """One of: `rrd` (a file), `url` (a running viewer), or neither (spawn a viewer with `executable`)."""

    rrd: Path | None = None
    url: str | None = None
    executable: str | None = None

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
        # rerun spawns `rerun` from PATH: put the one found first (the venv's, when rig runs unactivated).
        os.environ["PATH"] = os.pathsep.join([str(Path(self.executable).parent), os.environ.get("PATH", "")])
        try:
            rec.spawn(port=DEFAULT_PORT, default_blueprint=layout)
        except (RuntimeError, OSError) as error:
            raise RigError(f"cannot start the rerun viewer ({_first_line(error)}); {_INSTEAD}") from None


def viewer_target(rrd: str | os.PathLike | None = None, connect: str | None = None) -> ViewerTarget:
    """The target for `--rrd FILE` / `--connect ADDRESS` / neither (spawn), checked now.

    Raises:
        RigError: no display or no viewer executable to spawn, or nothing listening at ADDRESS.
    """
    if rrd is not None:
        parent = Path(rrd).resolve().parent
        if not parent.is_dir():
            raise RigError(f"{rrd}: no folder {parent} to write the recording in")
        return ViewerTarget(rrd=Path(rrd))
    if connect is not None:
        host, port, url = _parse_address(connect)
        _require_listening(host, port, connect)
        return ViewerTarget(url=url)
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise RigError("no display to open the rerun viewer on (DISPLAY and WAYLAND_DISPLAY are unset); "
                       f"{_INSTEAD}, or give --connect HOST:PORT of a viewer running elsewhere")
    executable = _viewer_executable()
    if executable is None:
        raise RigError("no rerun viewer executable (`rerun`, installed with rerun-sdk) next to this Python or on "
                       f"PATH; reinstall rerun-sdk, or {_INSTEAD}")
    return ViewerTarget(executable=executable)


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


def _require_listening(host: str, port: int, address: str) -> None:
    try:
        with socket.create_connection((host, port), timeout=3.0):
            return
    except OSError as error:
        reason = error.strerror or type(error).__name__
        raise RigError(f"cannot reach a rerun viewer at {address} ({reason}); start one there with `rerun`, "
                       f"or {_INSTEAD}") from None


def _first_line(error: BaseException) -> str:
    return (str(error).splitlines() or [type(error).__name__])[0][:120]
