"""The backend registry: specs, roles, typed rig.toml options, a new backend in one registration, pacing."""

from __future__ import annotations

import sys
import time
import types

import pytest

from drivers.backends import BACKENDS, BackendError, BackendKind, OpenContext, Role, load_rig_config, open_source
from drivers.interface import Backend, DeviceInfo, EventEncoding, EventPacket
from drivers.pacing import PacedSource


@pytest.mark.parametrize("spec, role, problem", [
    ("webcam", "rs", "unknown backend 'webcam'; known: sim, replay:PATH, lucid[:SERIAL], genicam[:CTI], "
                     "prophesee[:SERIAL]"),
    ("prophesee", "rs", "prophesee is an event camera backend: use it with --ev"),
    ("lucid", "ev", "lucid is an RS camera backend: use it with --rs"),
    ("replay", "ev", "replay needs a path: replay:PATH"),
    ("sim:3", "rs", "sim takes nothing after ':'"),
])
def test_bad_specs_get_one_line_errors(spec, role, problem):
    with pytest.raises(BackendError) as info:
        open_source(spec, role)
    assert str(info.value).startswith(problem) and "\n" not in str(info.value)


@pytest.mark.parametrize("toml, problem", [
    ('[lucid]\nfps = "fast"\n', "[lucid] fps must be a number"),
    ("[lucid]\nfps = -3\n", "[lucid] fps must be positive"),
    ("[lucid]\nshutter = 3\n", "[lucid] has unknown key(s) ['shutter']; known: pixel_format, exposure_us"),
    ('[lucid]\npixel_format = "YUV422"\n', "[lucid] pixel_format 'YUV422' is not one of Mono8"),
    ("[genicam]\nmax_frames = 2.5\n", "[genicam] max_frames must be an integer"),
    ("[prophesee]\nbiases = {bias_diff_on = 1.5}\n", "[prophesee] biases must be a table of integer values"),
    ("[prophesee]\nerc_rate = 0\n", "[prophesee] erc_rate must be positive"),
    ("prophesee = 3\n", "[prophesee] must be a table of settings"),
])
def test_rig_toml_camera_tables_are_validated_where_the_backends_are(tmp_path, toml, problem):
    path = tmp_path / "rig.toml"
    path.write_text(toml)
    with pytest.raises(BackendError) as info:
        load_rig_config(path)
    assert str(info.value).startswith(f"{path}: {problem}") and "\n" not in str(info.value)


@pytest.mark.hardware_fake
def test_options_reach_the_backend_typed(monkeypatch, tmp_path):
    from sdk_fakes import FakeHal

    path = tmp_path / "rig.toml"
    path.write_text("[prophesee]\nerc_rate = 20000000\n[prophesee.biases]\nbias_diff_on = 12\n")
    monkeypatch.setitem(sys.modules, "metavision_hal", FakeHal("5.1"))
    source = open_source("prophesee:00ca0009", Role.EVENTS, config=load_rig_config(path), where=str(path))
    assert source.serial == "00ca0009" and source.options.biases == {"bias_diff_on": 12}
    assert source.options.erc_rate == 20_000_000


class _Ticker(Backend):
    """A one-module camera: what a new backend needs to be recordable."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.info = DeviceInfo(model="ticker", serial="1", width=4, height=2, backend="ticker", live=True,
                               encoding=EventEncoding.EVT2)

    def packets(self):
        self._start_pass("packets")
        return (EventPacket(data=b"\0\0\0\0", seq=k, width=4, height=2, host_time_ns=k * 20_000_000,
                            encoding=EventEncoding.EVT2) for k in range(self.n))


def test_a_new_camera_is_one_module_and_one_registration(monkeypatch):
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class TickerOptions:
        n: int = 3

    module = types.ModuleType("ticker_backend")
    module.TickerOptions = TickerOptions
    module.open_ticker = lambda arg, role, options, context: _Ticker(options.n)
    monkeypatch.setitem(sys.modules, "ticker_backend", module)
    monkeypatch.setitem(BACKENDS, "ticker", BackendKind("ticker", (Role.EVENTS,), "ticker_backend:open_ticker",
                                                        "a test camera", options="ticker_backend:TickerOptions"))
    with open_source("ticker", "ev", config={"ticker": {"n": 5}}) as source:
        assert [p.seq for p in source.packets()] == [0, 1, 2, 3, 4]
    with pytest.raises(BackendError, match=r"\[ticker\] n must be an integer"):
        open_source("ticker", "ev", config={"ticker": {"n": "five"}})


def test_pacing_wraps_any_source():
    paced = PacedSource(_Ticker(6), factor=2.0)
    start = time.monotonic()
    with paced:
        assert paced.info.backend == "ticker"
        seqs = [p.seq for p in paced.packets()]
    assert seqs == list(range(6)) and time.monotonic() - start >= 0.9 * 5 * 0.02 / 2.0
    with pytest.raises(ValueError, match="positive"):
        PacedSource(_Ticker(1), factor=0)


def test_sim_needs_a_duration_and_shares_one_rig():
    context = OpenContext(duration_s=0.1)
    rs, ev = open_source("sim", "rs", context=context), open_source("sim", "ev", context=context)
    assert rs.rig is ev.rig is context.shared["sim_rig"] and not rs.info.live
    with pytest.raises(BackendError, match="needs a duration"):
        open_source("sim", "rs")


def test_packets_say_their_encoding():
    with pytest.raises(TypeError, match="encoding"):
        EventPacket(data=b"", seq=0, width=1, height=1)  # no silent evt3
    assert EventPacket(data=b"", seq=0, width=1, height=1, encoding="EVT 2.1").encoding is EventEncoding.EVT21
    with pytest.raises(ValueError, match="unknown event encoding 'evt4'; known: evt2, evt21, evt3"):
        EventPacket(data=b"", seq=0, width=1, height=1, encoding="evt4")
    assert f"{EventEncoding.EVT3}" == "evt3"  # sessions store the same strings as before
