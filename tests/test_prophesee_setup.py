"""A Prophesee camera whose set-up fails after it was opened is released, whatever step failed."""

from __future__ import annotations

import pytest
from sdk_fakes import OPENEB_VERSIONS, FakeHal

from drivers.errors import DeviceError
from drivers.prophesee import PropheseeEventSource, PropheseeOptions

pytestmark = [pytest.mark.hardware_fake]

FAILURES = [  # (FakeHal arguments, rig.toml [prophesee] options, the one-line error)
    ({"trigger_in": "raise"}, {}, "Prophesee camera set-up failed: HalException: Trigger In channel cannot be enabled"),
    ({"trigger_in": "refuse"}, {}, "refused to enable Trigger In's main channel"),
    ({"trigger_in": "absent"}, {}, "has no Trigger In"),
    ({}, {"biases": {"bias_diff_on": 500}}, "bias_diff_on = 500 is outside its range -85..140"),
    ({}, {"biases": {"bias_dif_on": 10}}, "no bias 'bias_dif_on'"),
    ({}, {"biases": {"bias_fo": 20}, "erc_rate": 2e9}, "erc_rate = 2000000000 is outside the camera's range"),
    ({"encoding": "EVT4"}, {}, "streams 'EVT4'; supported"),
]


@pytest.mark.parametrize("version", OPENEB_VERSIONS)
@pytest.mark.parametrize("fake, options, problem", FAILURES)
def test_a_failed_set_up_releases_the_device(version, fake, options, problem):
    hal = FakeHal(version, **fake)
    source = PropheseeEventSource(options=PropheseeOptions(**options), hal=hal)
    with pytest.raises(DeviceError) as raised:
        source.open()
    # Released while the error is still held (a recorder that keeps it, a retry): the camera is free again.
    assert hal.open_devices() == 0
    assert problem in str(raised.value) and "\n" not in str(raised.value), raised.value
    assert source._device is None and source._stream is None
    with pytest.raises(RuntimeError, match=r"call open\(\) first"):
        source.packets().__next__()


@pytest.mark.parametrize("version", OPENEB_VERSIONS)
def test_an_opened_camera_is_held_until_closed(version):
    hal = FakeHal(version, b"\0" * 16)
    source = PropheseeEventSource(options=PropheseeOptions(biases={"bias_fo": 20}, erc_rate=1e6), hal=hal)
    source.open()
    assert hal.open_devices() == 1 and hal.enabled == [0] and hal.biases["bias_fo"] == 20
    source.close()
    assert hal.open_devices() == 0
    with PropheseeEventSource(hal=hal) as again:  # a released camera opens again
        assert again.info.serial == hal.serial and hal.open_devices() == 1


def test_ctrl_c_during_set_up_releases_the_device(monkeypatch):
    hal = FakeHal("5.1")

    def interrupted(device, biases):
        raise KeyboardInterrupt

    monkeypatch.setattr("drivers.prophesee._set_biases", interrupted)
    with pytest.raises(KeyboardInterrupt):
        PropheseeEventSource(hal=hal).open()
    assert hal.open_devices() == 0
