"""`rig export SESSION --rosbag DIR`: a rosbag2 directory that rosbags reads back message for message."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from ruamel.yaml import YAML

from drivers.session import messages
from drivers.session.reader import SessionReader
from drivers.sim import EventCameraConfig, RSCameraConfig, SceneConfig, SimConfig
from rig.cli import main
from rig.simulate import simulate_session

RIG = SimConfig(rs=RSCameraConfig(width=64, height=48, fps=40, line_time_ns=100_000, exposure_ns=1_000_000),
                events=EventCameraConfig(width=64, height=48), scene=SceneConfig(name="objects", speed=300), seed=2)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    simulate_session(root / "s.mcap", RIG, 0.15, truth_per_frame=1)
    assert main(["export", str(root / "s.mcap"), "--rosbag", str(root / "bag")]) == 0
    return root / "s.mcap", root / "bag"


def _session_messages(path):
    with open(path, "rb") as f:
        return [(c.topic, s.name, m.log_time, bytes(m.data)) for s, c, m in make_reader(f).iter_messages(
            log_time_order=False)]


def test_every_message_reads_back_with_rosbags(exported):
    session, bag = exported
    want = _session_messages(session)
    with AnyReader([bag]) as reader:
        got = [(c.topic, c.msgtype, t, bytes(raw)) for c, t, raw in reader.messages()]
        decoded = {c.topic: reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()}
    # rosbags yields in log-time order, which per topic is the session's order: a log time that would go
    # back within a topic (host jitter between event packets) takes the one before it.
    for topic in {w[0] for w in want}:
        mine = [w for w in want if w[0] == topic]
        times = np.maximum.accumulate([w[2] for w in mine]).tolist()
        assert [g for g in got if g[0] == topic] == [(*w[:2], t, w[3]) for w, t in zip(mine, times, strict=True)]
    assert len(got) == len(want)
    with SessionReader(session) as s:
        last_frame, (last_packet, last_time_base) = list(s.frames())[-1], list(s.packets_with_time_base())[-1]
    np.testing.assert_array_equal(messages.image_from_message(decoded[messages.IMAGE_TOPIC]), last_frame.image)
    assert bytes(decoded[messages.EVENTS_TOPIC].events) == last_packet.data
    # The time base the session stores (drivers/time_base.py); event_camera_msgs leaves it free for evt3.
    assert decoded[messages.EVENTS_TOPIC].encoding == "evt3"
    assert decoded[messages.EVENTS_TOPIC].time_base == last_time_base > 0
    assert decoded[messages.READOUT_TOPIC].exposure_start_ns == last_frame.exposure_start_ns


def test_metadata_yaml_is_what_ros2_bag_reads(exported):
    session, bag = exported
    info = YAML(typ="safe").load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 8 and info["storage_identifier"] == "mcap"
    assert [(bag / f).is_file() for f in info["relative_file_paths"]] == [True]
    times = [t for _, _, t, _ in _session_messages(session)]  # the first and last of any topic are unchanged
    assert info["message_count"] == len(times) == info["files"][0]["message_count"]
    assert info["starting_time"]["nanoseconds_since_epoch"] == min(times)
    assert info["duration"]["nanoseconds"] == max(times) - min(times)
    with SessionReader(session) as s:
        counts = s.topic_counts()
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert {name: t["message_count"] for name, t in topics.items()} == counts
    for t in topics.values():
        qos = YAML(typ="safe").load(t["topic_metadata"]["offered_qos_profiles"])
        assert qos[0]["reliability"] == 1 and qos[0]["history"] == 1 and qos[0]["depth"] > 0  # reliable, keep_last
        assert t["topic_metadata"]["serialization_format"] == "cdr"
        assert t["topic_metadata"]["type_description_hash"].startswith("RIHS01_")
    assert topics[messages.EVENTS_TOPIC]["topic_metadata"]["type"] == messages.EVENTS_TYPE


def test_exported_bag_imports_back_to_the_same_session(exported, tmp_path):
    session, bag = exported
    back = tmp_path / "back.mcap"
    assert main(["import", "--bag", str(bag), "--out", str(back)]) == 0  # /rs/image, timed by /rs/readout
    with SessionReader(session) as a, SessionReader(back) as b:
        for x, y in zip(a.frames(), b.frames(), strict=True):
            np.testing.assert_array_equal(x.image, y.image)
            assert (x.exposure_start_ns, x.exposure_ns, x.line_time_ns, x.frame_id, x.host_time_ns, x.bit_depth) == \
                   (y.exposure_start_ns, y.exposure_ns, y.line_time_ns, y.frame_id, y.host_time_ns, y.bit_depth)
        # A packet's host time is its header stamp: exact, though its log time may have been moved up.
        assert [(p.data, p.host_time_ns) for p in a.packets()] == [(p.data, p.host_time_ns) for p in b.packets()]


def test_export_refusals_are_one_line_and_leave_nothing(exported, tmp_path, capsys):
    session, bag = exported
    assert main(["export", str(session), "--rosbag", str(bag)]) == 1
    assert "exists already" in capsys.readouterr().err
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(session.read_bytes()[:20_000])
    assert main(["export", str(cut), "--rosbag", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert "cut.mcap" in err and err.count("\n") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.mcap"]
