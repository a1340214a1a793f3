"""One contract for every registered backend, opened through the registry as `rig record` opens it.

Variants: the simulated rig, a recorded session, the TLSimu GenTL producer through harvesters, and
the vendor SDK fakes of every supported version (tests/sdk_fakes.py), installed as the modules the
backends import. Every registered backend and role must have a variant here.
"""

from __future__ import annotations

import itertools
import sys
import threading
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from sdk_fakes import OPENEB_VERSIONS, FakeArenaDevice, FakeHal, fake_arena, tlsimu_producer

from drivers.backends import BACKENDS, OpenContext, Role, open_source
from drivers.events import EVENT_DTYPE, TRIGGER_DTYPE
from drivers.interface import EventEncoding, EventPacket, EventSource, FrameSource, RSFrame, decode_packets
from drivers.sim import EventCameraConfig, RSCameraConfig, SceneConfig, SimConfig
from drivers.stream_encoder import StreamEncoder

SIM = SimConfig(rs=RSCameraConfig(width=96, height=64, fps=50, line_time_ns=50_000, exposure_ns=500_000),
                events=EventCameraConfig(width=80, height=60), scene=SceneConfig(name="pan", speed=300.0), seed=3)
N_ITEMS = 3


def synthetic_stream(encoding: str, width: int = 1280, height: int = 720, n: int = 20_000) -> tuple[bytes, np.ndarray]:
    rng = np.random.default_rng(1)
    cd = np.zeros(n, EVENT_DTYPE)
    cd["x"], cd["y"] = rng.integers(0, width, n), rng.integers(0, height, n)
    cd["p"], cd["t"] = rng.integers(0, 2, n), np.sort(rng.integers(0, 200_000, n))
    triggers = np.zeros(4, TRIGGER_DTYPE)
    triggers["t"], triggers["p"] = [1000, 6000, 51000, 56000], [1, 0, 1, 0]
    return StreamEncoder(encoding, width=width, height=height).encode(cd, triggers), cd


@dataclass
class Variant:
    name: str
    backend: str
    role: Role
    spec: str
    config: dict
    expect_encoding: EventEncoding | None = None
    expect_cd: np.ndarray | None = None
    delivered: Callable[[], bool] | None = None  # a live fake has sent all it has: close to end the stream


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    from rig.simulate import simulate_session

    path = tmp_path_factory.mktemp("contract") / "sim.mcap"
    simulate_session(path, SIM, 0.15, truth_per_frame=0)
    return path


VARIANTS = (["sim-rs", "sim-ev", "replay-rs", "replay-ev", "genicam-tlsimu", "lucid-arena-2.0.1", "lucid-arena-1.0"]
            + [f"prophesee-openeb-{v}-{enc}" for v in OPENEB_VERSIONS for enc in ("EVT3", "EVT2")])


def _variant(name: str, monkeypatch, session: Path) -> Variant:
    if name.startswith("sim"):
        role = Role.RS if name.endswith("rs") else Role.EVENTS
        return Variant(name, "sim", role, "sim", {}, EventEncoding.EVT3 if role is Role.EVENTS else None)
    if name.startswith("replay"):
        role = Role.RS if name.endswith("rs") else Role.EVENTS
        return Variant(name, "replay", role, f"replay:{session}", {},
                       EventEncoding.EVT3 if role is Role.EVENTS else None)
    if name == "genicam-tlsimu":
        return Variant(name, "genicam", Role.RS, f"genicam:{tlsimu_producer()}",
                       {"genicam": {"max_frames": 6, "ptp_timeout_s": 0.1}})
    if name.startswith("lucid"):
        pkg = fake_arena(FakeArenaDevice(name.rsplit("-", 1)[1], n_frames=6))
        monkeypatch.setitem(sys.modules, "arena_api", pkg)
        monkeypatch.setitem(sys.modules, "arena_api.system", pkg.system)
        monkeypatch.setitem(sys.modules, "arena_api.buffer", pkg.buffer)
        return Variant(name, "lucid", Role.RS, "lucid:223400123",
                       {"lucid": {"pixel_format": "Mono8", "exposure_us": 800.0, "fps": 30.0, "ptp_timeout_s": 1.0}})
    _, _, version, encoding = name.split("-")
    payload, cd = synthetic_stream(encoding)
    hal = FakeHal(version, payload, chunk=10_001, encoding=encoding)
    monkeypatch.setitem(sys.modules, "metavision_hal", hal)
    return Variant(name, "prophesee", Role.EVENTS, "prophesee", {"prophesee": {"biases": {"bias_diff_on": 12}}},
                   EventEncoding.parse(encoding), cd, lambda: hal.stream.pos >= len(payload))


def _until_closed(source, iterate, delivered: Callable[[], bool]) -> list:
    """A live stream never ends by itself: read it in a thread, close the source once all was sent."""
    items: list = []
    reader = threading.Thread(target=lambda: items.extend(iterate()), daemon=True)
    reader.start()
    deadline = time.monotonic() + 20
    while not delivered() and time.monotonic() < deadline:
        time.sleep(0.01)
    with pytest.raises(RuntimeError, match="single-pass"):
        next(iter(iterate()))
    source.close()
    reader.join(5)
    assert not reader.is_alive(), "closing the source did not end its stream"
    return items


def test_every_registered_backend_and_role_has_a_contract_variant():
    covered = {(v.split("-")[0], role) for v in VARIANTS
               for role in ((Role.RS,) if v.endswith("rs") or v.startswith(("genicam", "lucid")) else
                            (Role.EVENTS,))}
    assert covered == {(name, role) for name, kind in BACKENDS.items() for role in kind.roles}


@pytest.mark.parametrize("name", [pytest.param(v, marks=pytest.mark.hardware_fake)  # the SDK fakes and TLSimu
                                  if v.startswith(("genicam", "lucid", "prophesee")) else v for v in VARIANTS])
def test_backend_contract(name, monkeypatch, session):
    v = _variant(name, monkeypatch, session)
    kind = BACKENDS[v.backend]
    source = open_source(v.spec, v.role, config=v.config, context=OpenContext(duration_s=0.15, sim_config=SIM))
    protocol = FrameSource if v.role is Role.RS else EventSource
    assert isinstance(source, protocol)
    iterate = source.frames if v.role is Role.RS else source.packets
    with pytest.raises(RuntimeError, match="open"):
        next(iter(iterate()))  # not opened yet
    # TLSimu has no ExposureActive or PTP nodes: the GenTL route says so and records anyway
    opening = pytest.warns(UserWarning, match="not configured") if v.backend == "genicam" else nullcontext()
    with opening:
        source.open()
    try:
        info = source.info
        assert info.backend == v.backend and info.live == kind.live
        assert info.width > 0 and info.height > 0 and info.model
        assert info.encoding == v.expect_encoding
        if v.delivered is None:
            items = list(itertools.islice(iterate(), N_ITEMS))
            with pytest.raises(RuntimeError, match="single-pass"):
                next(iter(iterate()))
        else:
            items = _until_closed(source, iterate, v.delivered)
    finally:
        source.close()
    assert len(items) >= N_ITEMS
    if v.role is Role.RS:
        for frame in items:
            assert isinstance(frame, RSFrame) and frame.image.shape[:2] == (info.height, info.width)
            assert frame.exposure_ns >= 0 and frame.line_time_ns >= 0 and frame.host_time_ns > 0
        assert len({f.frame_id for f in items}) == len(items)
    else:
        assert all(isinstance(p, EventPacket) and p.encoding == info.encoding for p in items)
        assert all((p.width, p.height) == (info.width, info.height) and p.data for p in items)
        assert [p.seq for p in items] == sorted(p.seq for p in items)
        cd = np.concatenate([d.cd for d in decode_packets(items)])
        if v.expect_cd is not None:  # every byte of the stream, in order, whatever the SDK version
            np.testing.assert_array_equal(cd, v.expect_cd)
