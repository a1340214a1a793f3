"""The replay backend's `pace` is `drivers.pacing.PacedSource`'s rule: same waits, same refusals."""

from __future__ import annotations

import pytest

from drivers import pacing
from drivers.pacing import PacedSource
from drivers.replay import ReplayEventSource, ReplayFrameSource
from drivers.sim import EventCameraConfig, RSCameraConfig, SceneConfig, SimConfig

SIM = SimConfig(rs=RSCameraConfig(width=48, height=32, fps=50, line_time_ns=50_000, exposure_ns=500_000),
                events=EventCameraConfig(width=40, height=30), scene=SceneConfig(name="pan", speed=300.0), seed=4)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    from rig.simulate import simulate_session

    path = tmp_path_factory.mktemp("replay_pacing") / "sim.mcap"
    simulate_session(path, SIM, 0.1, truth_per_frame=0)
    return path


class _Clock:
    """Stands in for `time` in drivers.pacing: sleeping moves the clock on, and each sleep is recorded."""

    def __init__(self) -> None:
        self.now, self.sleeps = 100.0, []

    def monotonic(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(round(seconds, 9))
        self.now += seconds


def _run(monkeypatch, source, stream: str) -> tuple[list, list]:
    clock = _Clock()
    monkeypatch.setattr(pacing, "time", clock)
    with source:
        items = [item.host_time_ns for item in getattr(source, stream)()]
    return items, clock.sleeps


@pytest.mark.parametrize("source_type, stream", [(ReplayFrameSource, "frames"), (ReplayEventSource, "packets")])
def test_replay_pace_waits_as_paced_source_does(session, monkeypatch, source_type, stream):
    own = _run(monkeypatch, source_type(session, pace=4.0), stream)
    wrapped = _run(monkeypatch, PacedSource(source_type(session), 4.0), stream)
    assert own == wrapped and len(own[1]) == len(own[0]) - 1  # every item after the first waited its turn
    items, sleeps = own
    assert sum(sleeps) == pytest.approx((items[-1] - items[0]) / 1e9 / 4.0)
    unpaced = _run(monkeypatch, source_type(session), stream)
    assert unpaced == (items, [])  # no pace: as fast as the file reads


@pytest.mark.parametrize("factor", [0, -1.0, float("nan")])
def test_replay_refuses_a_pace_paced_source_refuses(session, factor):
    with pytest.raises(ValueError, match="pacing factor must be positive"):
        PacedSource(ReplayFrameSource(session), factor)
    with pytest.raises(ValueError, match="pacing factor must be positive"):
        ReplayFrameSource(session, pace=factor)  # at once, not when the first frame is read (0 was "unpaced")
