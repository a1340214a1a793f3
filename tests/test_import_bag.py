"""`rig import --bag`: ROS 2 bags as the drivers record them, in both storages, split, with and without metadata.

Bags are built with `rosbags`' writer the way rosbag2 lays them out: metavision_driver's
EventPacket messages (evt3 from the real sample bags, evt2 and evt21 built here) and camera
drivers' sensor_msgs Image / CompressedImage.
"""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from ruamel.yaml import YAML
from synthetic_events import random_stream
from test_evt_words import evt21_bytes, evt21_word

import drivers
from drivers.interface import decode_packets
from drivers.session import messages
from drivers.session.reader import SessionReader
from drivers.stream_encoder import StreamEncoder
from rig.bag_reader import Bag
from rig.cli import main
from rig.import_bag import FrameTiming
from rig.importer import import_session

EVENTS = "event_camera_msgs/msg/EventPacket"
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"


def _store():
    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(messages.MSGDEFS[EVENTS].split("=" * 80)[0], EVENTS))
    return store


STORE = _store()
Header = STORE.types["std_msgs/msg/Header"]
Time = STORE.types["builtin_interfaces/msg/Time"]


def _header(ns: int, frame_id: str = "cam"):
    return Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id=frame_id)


def packet_msg(data: bytes, seq: int, stamp_ns: int, *, encoding="evt3", width=1280, height=720):
    """What metavision_driver publishes: time_base 0 (unused for evt*), header.stamp = host arrival time."""
    return STORE.types[EVENTS](header=_header(stamp_ns, "0109"), height=height, width=width, seq=seq, time_base=0,
                               encoding=encoding, is_bigendian=False, events=np.frombuffer(data, np.uint8))


def image_msg(image: np.ndarray, encoding: str, stamp_ns: int):
    data = np.ascontiguousarray(image)
    channels = 1 if image.ndim == 2 else image.shape[2]
    return STORE.types[IMAGE](header=_header(stamp_ns), height=image.shape[0], width=image.shape[1],
                              encoding=encoding, is_bigendian=0, step=image.shape[1] * channels * image.itemsize,
                              data=data.view(np.uint8).ravel())


def compressed_msg(image: np.ndarray, fmt: str, stamp_ns: int):
    ok, buf = cv2.imencode(".png", image)
    assert ok
    return STORE.types[COMPRESSED](header=_header(stamp_ns), format=fmt, data=buf.ravel())


def write_bag(path, topics: dict, *, storage="mcap", split: int = 1, metadata=True):
    """A rosbag2 directory: topics = {name: (type, [(log_ns, msg), ...])}, messages dealt into `split` files."""
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    everything = sorted((t, name, msgtype, msg) for name, (msgtype, msgs) in topics.items() for t, msg in msgs)
    parts = np.array_split(np.arange(len(everything)), split)
    path.mkdir(parents=True)
    files, infos = [], []
    for k, idx in enumerate(parts):
        part = path.parent / f"{path.name}.part{k}"
        with Writer(part, version=8, storage_plugin=plugin) as writer:
            conns = {name: writer.add_connection(name, msgtype, typestore=STORE)
                     for name, (msgtype, _) in topics.items()}
            for i in idx:
                t, name, msgtype, msg = everything[i]
                writer.write(conns[name], t, STORE.serialize_cdr(msg, msgtype))
        info = YAML(typ="safe").load((part / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        source = part / info["relative_file_paths"][0]
        target = path / f"{path.name}_{k}.{storage if storage == 'mcap' else 'db3'}"
        shutil.move(source, target)
        shutil.rmtree(part)
        files.append(target.name)
        infos.append(info)
    if metadata:
        info = infos[0]
        info["relative_file_paths"] = files
        info["files"] = [{**i["files"][0], "path": f} for i, f in zip(infos, files, strict=True)]
        info["message_count"] = len(everything)
        for topic in info["topics_with_message_count"]:
            topic["message_count"] = len(topics[topic["topic_metadata"]["name"]][1])
        with open(path / "metadata.yaml", "w") as f:
            YAML(typ="safe").dump({"rosbag2_bagfile_information": info}, f)
    return path


def _session_events(path):
    with SessionReader(path) as s:
        decoded = list(decode_packets(s.packets()))
    return np.concatenate([d.cd for d in decoded]), np.concatenate([d.triggers for d in decoded])


def _real_packets(prophesee_dir, name="event_camera_codecs__test_data_evt3_trigger_0.db3"):
    with Bag(prophesee_dir / name) as bag:
        return list(bag.messages("/event_camera/events"))


@pytest.mark.parametrize("storage, split, metadata", [("mcap", 1, True), ("mcap", 3, True), ("mcap", 12, False),
                                                      ("sqlite3", 2, True)])
def test_real_driver_packets_in_any_layout_import_to_the_raw_files_events(prophesee_dir, tmp_path, storage, split,
                                                                          metadata):
    packets = _real_packets(prophesee_dir)
    bag = write_bag(tmp_path / "bag", {"/event_camera/events": (EVENTS, packets)}, storage=storage, split=split,
                    metadata=metadata)
    out = tmp_path / "s.mcap"
    assert main(["import", "--bag", str(bag), "--out", str(out)]) == 0
    cd, tr = _session_events(out)
    want = drivers.read_events(prophesee_dir / "event_camera_codecs__evt3_trigger_1280x720.raw")
    np.testing.assert_array_equal(cd, want.cd)
    np.testing.assert_array_equal(tr, want.triggers)
    with SessionReader(out) as s:
        hosts = [p.host_time_ns for p in s.packets()]
    # This bag was re-recorded: its stamps are a year before the bag's times, so the bag's times are the host's.
    assert hosts == [t for t, _ in packets]


def test_mcap_bag_through_events_flag_and_single_files(prophesee_dir, tmp_path):
    # The first failure: `rig import --events BAGDIR` on an MCAP-storage bag; and a lone .mcap file.
    bag = write_bag(tmp_path / "bag", {"/event_camera/events": (EVENTS, _real_packets(prophesee_dir))})
    want = drivers.read_events(prophesee_dir / "event_camera_codecs__evt3_trigger_1280x720.raw")
    for source in (bag, bag / "bag_0.mcap"):
        out = tmp_path / f"{source.name}.session.mcap"
        import_session(out, events=source)
        np.testing.assert_array_equal(_session_events(out)[0], want.cd)


def test_metadata_with_empty_storage_identifier(prophesee_dir, tmp_path):
    # rosbag2 leaves storage_identifier empty in some MCAP bags (event_camera_py's test_events_2 is one).
    bag = write_bag(tmp_path / "bag", {"/event_camera/events": (EVENTS, _real_packets(prophesee_dir))})
    meta = bag / "metadata.yaml"
    meta.write_text(meta.read_text().replace("storage_identifier: mcap", "storage_identifier: ''"))
    counts = import_session(tmp_path / "s.mcap", bag=bag)
    assert counts["events"] == 82469


@pytest.mark.parametrize("encoding", ["evt2", "evt21"])
def test_evt2_and_evt21_packets_are_reencoded_exactly(tmp_path, encoding):
    w, h = 640, 480
    if encoding == "evt2":
        cd, tr = random_stream(5, 3000, width=w, height=h, t0=1_000_000, max_gap=40, runs=True, n_triggers=6,
                               max_id=0)
        cd = cd[np.argsort(cd["t"], kind="stable")]
        enc = StreamEncoder("EVT2", width=w, height=h)
        cuts = np.linspace(0, len(cd), 6).astype(int)
        ends = [*cd["t"][cuts[1:-1]].tolist(), 1 << 60]
        chunks = [enc.encode(cd[a:b], tr[(tr["t"] >= cd["t"][a]) & (tr["t"] < end)])
                  for a, b, end in zip(cuts[:-1], cuts[1:], ends, strict=True)]
    else:
        words = [evt21_word(0, high=0x40)]
        for k in range(200):
            words += [evt21_word(k % 2, ts=k % 64, x=(k * 32) % 608, y=k % h, mask=0b1011 | (k << 8) & 0xFF00),
                      evt21_word(0x8, high=0x40 + k // 64 + 1) if k % 64 == 63 else evt21_word(0xA, ts=k % 64, p=k % 2)]
        raw = evt21_bytes(words, legacy=False)
        chunks = [raw[i:i + 800] for i in range(0, len(raw), 800)]  # cut on word boundaries, as the SDK does
    want_cd, want_tr = drivers.StreamDecoder(encoding.upper(), w, h).decode(b"".join(chunks))
    assert len(want_cd) > 500 and len(want_tr) > 0
    msgs = [(1_000 + k, packet_msg(c, k, 5_000 + k, encoding=encoding, width=w, height=h))
            for k, c in enumerate(chunks)]
    bag = write_bag(tmp_path / "bag", {"/event_camera/events": (EVENTS, msgs)})
    import_session(tmp_path / "s.mcap", bag=bag)
    cd, tr = _session_events(tmp_path / "s.mcap")
    np.testing.assert_array_equal(cd, want_cd)
    np.testing.assert_array_equal(tr, want_tr)
    with SessionReader(tmp_path / "s.mcap") as s:
        packets = list(s.packets())
    assert {p.encoding for p in packets} == {"evt3"}
    assert [p.host_time_ns for p in packets] == [5_000 + k for k in range(len(chunks))]  # the driver's stamps


def _frames_bag(tmp_path, kinds: dict, n=4, size=(40, 30), stamp0=1_700_000_000_000_000_000, period=50_000_000):
    """A bag with one image topic per entry of kinds: {topic: (msgtype, encoding or format)}."""
    rng = np.random.default_rng(1)
    topics, truth = {}, {}
    for topic, (msgtype, enc) in kinds.items():
        msgs, images = [], []
        for k in range(n):
            if enc.startswith(("rgb8", "bgr8")):
                img = rng.integers(0, 256, (size[1], size[0], 3), np.uint8)
            elif enc == "bgra8":
                img = rng.integers(0, 256, (size[1], size[0], 4), np.uint8)
            elif "16" in enc.split(";")[0]:
                img = rng.integers(0, 4096, (size[1], size[0]), np.uint16)
            else:
                img = rng.integers(0, 256, (size[1], size[0]), np.uint8)
            images.append(img)
            stamp = stamp0 + k * period
            if msgtype == IMAGE:
                msgs.append((stamp + 3_000_000, image_msg(img, enc, stamp)))
            else:
                bgr = img[..., ::-1] if img.ndim == 3 else img  # OpenCV writes what it thinks is BGR
                msgs.append((stamp + 3_000_000, compressed_msg(bgr, enc, stamp)))
        topics[topic] = (msgtype, msgs)
        truth[topic] = images
    return topics, truth


@pytest.mark.parametrize("msgtype, encoding, fmt", [
    (IMAGE, "mono8", "mono8"), (IMAGE, "mono16", "mono16"), (IMAGE, "bayer_rggb8", "bayer_rggb8"),
    (IMAGE, "bayer_gbrg16", "bayer_gbrg16"), (IMAGE, "rgb8", "rgb8"), (IMAGE, "bgr8", "rgb8"),
    (IMAGE, "bgra8", "rgb8"), (IMAGE, "16UC1", "mono16"),
    (COMPRESSED, "mono8; png compressed mono8", "mono8"), (COMPRESSED, "rgb8; png compressed bgr8", "rgb8"),
    (COMPRESSED, "bayer_rggb8; png compressed bayer_rggb8", "bayer_rggb8"),
])
def test_image_topics_become_frames(tmp_path, msgtype, encoding, fmt):
    topics, truth = _frames_bag(tmp_path, {"/camera/image_raw": (msgtype, encoding)})
    bag = write_bag(tmp_path / "bag", topics)
    out = tmp_path / "s.mcap"
    assert main(["import", "--bag", str(bag), "--exposure-us", "2000", "--line-time-us", "12.5",
                 "--out", str(out)]) == 0
    with SessionReader(out) as s:
        frames = list(s.frames())
    assert len(frames) == 4 and {f.pixel_format for f in frames} == {fmt}
    for f, img, (log_ns, msg) in zip(frames, truth["/camera/image_raw"], topics["/camera/image_raw"][1], strict=True):
        want = {"bgr8": img[..., ::-1], "bgra8": img[..., 2::-1]}.get(encoding, img)
        np.testing.assert_array_equal(f.image, want)
        assert f.exposure_start_ns == messages.stamp_ns(msg.header.stamp) and f.host_time_ns == log_ns
        assert f.exposure_ns == 2_000_000 and f.line_time_ns == 12_500
    assert frames[0].bit_depth == (16 if "16" in encoding.split(";")[0] else 8)
    assert main(["import", "--bag", str(bag), "--exposure-us", "2000", "--bit-depth", "12", "--out", str(out)]) == 0
    with SessionReader(out) as s:
        assert next(s.frames()).bit_depth == (12 if frames[0].image.dtype == np.uint16 else 8)


@pytest.mark.parametrize("stamp, shift_ns", [("start", 0), ("middle", (29 * 12_500 + 2_000_000) // 2),
                                             ("end", 29 * 12_500 + 2_000_000)])
def test_frame_stamp_meaning(tmp_path, stamp, shift_ns):
    topics, _ = _frames_bag(tmp_path, {"/cam": (IMAGE, "mono8")})
    bag = write_bag(tmp_path / "bag", topics)
    timing = FrameTiming(exposure_us=2000, line_time_us=12.5, stamp=stamp)
    import_session(tmp_path / "s.mcap", bag=bag, timing=timing)
    with SessionReader(tmp_path / "s.mcap") as s:
        starts = [f.exposure_start_ns for f in s.frames()]
    assert starts == [messages.stamp_ns(m.header.stamp) - shift_ns for _, m in topics["/cam"][1]]


def test_frame_timing_from_csv_and_rig_toml(tmp_path):
    topics, _ = _frames_bag(tmp_path, {"/cam": (IMAGE, "mono8")})
    bag = write_bag(tmp_path / "bag", topics)
    csv = tmp_path / "times.csv"
    csv.write_text("frame,exposure_start_us,exposure_us,line_time_us\n" +
                   "".join(f"{k},{1000 + 50_000 * k},{300 + k},20.5\n" for k in range(4)))
    out = tmp_path / "csv.mcap"
    assert main(["import", "--bag", str(bag), "--frame-times", str(csv), "--out", str(out)]) == 0
    with SessionReader(out) as s:
        frames = list(s.frames())
    assert [f.exposure_start_ns for f in frames] == [(1000 + 50_000 * k) * 1000 for k in range(4)]
    assert [f.exposure_ns for f in frames] == [(300 + k) * 1000 for k in range(4)] and frames[0].line_time_ns == 20_500
    toml = tmp_path / "rig.toml"
    toml.write_text("[lucid]\nexposure_us = 4000\nline_time_us = 9.5\n")
    out = tmp_path / "toml.mcap"
    assert main(["import", "--bag", str(bag), "--config", str(toml), "--exposure-us", "3000", "--out", str(out)]) == 0
    with SessionReader(out) as s:
        frame = next(s.frames())
    assert (frame.exposure_ns, frame.line_time_ns) == (3_000_000, 9_500)  # the flag wins, the table fills in


def test_topics_chosen_by_type_or_flag(prophesee_dir, tmp_path, capsys):
    packets = _real_packets(prophesee_dir)[:20]
    topics, _ = _frames_bag(tmp_path, {"/left/image_raw": (IMAGE, "mono8"), "/right/image_raw": (IMAGE, "mono8")})
    topics["/event_camera/events"] = (EVENTS, packets)
    bag = write_bag(tmp_path / "bag", topics)
    out = tmp_path / "s.mcap"
    assert main(["import", "--bag", str(bag), "--exposure-us", "100", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "/left/image_raw, /right/image_raw" in err and "--rs-topic" in err and err.count("\n") == 1
    assert not out.exists()
    assert main(["import", "--bag", str(bag), "--exposure-us", "100", "--rs-topic", "/right/image_raw",
                 "--out", str(out)]) == 0
    assert "no line time given" in capsys.readouterr().err  # a warning: rig calibrate line-time can measure it
    with SessionReader(out) as s:
        counts = s.topic_counts()
        rig = s.metadata()["rig"]
    assert counts[messages.IMAGE_TOPIC] == 4 and counts[messages.EVENTS_TOPIC] == 20
    assert "receive times" in rig["clocks"]


def test_events_flag_on_a_bag_with_two_event_cameras(prophesee_dir, tmp_path, capsys):
    packets = _real_packets(prophesee_dir)
    bag = write_bag(tmp_path / "stereo", {"/left/events": (EVENTS, packets), "/right/events": (EVENTS, packets[:10])})
    out = tmp_path / "s.mcap"
    assert main(["import", "--events", str(bag), "--out", str(out)]) == 1
    assert "several event topics (/left/events, /right/events)" in capsys.readouterr().err and not out.exists()
    assert main(["import", "--events", str(bag), "--events-topic", "/right/events", "--out", str(out)]) == 0
    with SessionReader(out) as s:
        assert s.topic_counts()[messages.EVENTS_TOPIC] == 10


def _bad_cases(prophesee_dir, tmp_path):
    strings = {"/chatter": ("std_msgs/msg/String", [(1, STORE.types["std_msgs/msg/String"](data="hi"))])}
    yield "no-topic", write_bag(tmp_path / "nothing", strings), "no image"
    libcaer = [(1, packet_msg(b"\0" * 64, 0, 1, encoding="libcaer_cmp"))]
    yield "encoding", write_bag(tmp_path / "caer", {"/ev": (EVENTS, libcaer)}), "'libcaer_cmp'"
    real = prophesee_dir / "event_camera_py__test_events_1.db3"
    cut = tmp_path / "cut.db3"
    cut.write_bytes(real.read_bytes()[:1_500_000])
    yield "truncated-db3", cut, "cut.db3: truncated or corrupt"
    bag = write_bag(tmp_path / "whole", {"/event_camera/events": (EVENTS, _real_packets(prophesee_dir))})
    data = (bag / "whole_0.mcap").read_bytes()
    (bag / "whole_0.mcap").write_bytes(data[: len(data) // 2])
    yield "truncated-mcap", bag, "whole_0.mcap: truncated or corrupt"
    (tmp_path / "one.mcap").write_bytes(data[: len(data) - 100])
    yield "truncated-file", tmp_path / "one.mcap", "one.mcap: truncated or corrupt"
    split = write_bag(tmp_path / "split", {"/event_camera/events": (EVENTS, _real_packets(prophesee_dir))}, split=2)
    (split / "split_1.mcap").unlink()
    yield "missing-split", split, "split_1.mcap listed in metadata.yaml are missing"
    topics, _ = _frames_bag(tmp_path, {"/cam": (IMAGE, "yuv422")})
    yield "image-encoding", write_bag(tmp_path / "yuv", topics), "'yuv422' is not supported"


def test_bad_bags_are_one_line_errors_and_write_nothing(prophesee_dir, tmp_path, capsys):
    for name, bag, message in _bad_cases(prophesee_dir, tmp_path):
        out = tmp_path / f"{name}.mcap"
        out.write_bytes(b"an older session")  # a failed import leaves what was there
        assert main(["import", "--bag", str(bag), "--exposure-us", "100", "--line-time-us", "10",
                     "--out", str(out)]) == 1, name
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, (name, err)
        assert out.read_bytes() == b"an older session" and not list(tmp_path.glob("*.partial")), name


def test_image_bag_needs_exposure(tmp_path, capsys):
    topics, _ = _frames_bag(tmp_path, {"/cam": (IMAGE, "mono8")})
    bag = write_bag(tmp_path / "bag", topics)
    assert main(["import", "--bag", str(bag), "--out", str(tmp_path / "s.mcap")]) == 1
    assert "--exposure-us" in capsys.readouterr().err and not (tmp_path / "s.mcap").exists()


def test_a_driver_bag_is_calibrated_and_corrected(tmp_path):
    """A simulated rig recorded as ROS 2 drivers would: sensor_msgs/Image stamped at the end of each frame's
    exposure, EventPacket evt3 stamped on arrival, in an MCAP bag. `rig calibrate sync` recovers the clock
    from the trigger edges in the events, and `rig correct` beats the RS frames."""
    from test_correct import RIG

    from calib.calibration import save
    from drivers.sim import SimRig
    from inference.dataset import true_calibration
    from inference.evaluate import psnr
    from rig.simulate import simulate_session

    rig = SimRig(RIG)
    frames = list(rig.frames(0.12))
    packets = list(rig.event_packets(0.12))
    rs = RIG.rs
    span = (rs.height - 1) * rs.line_time_ns + rs.exposure_ns
    images = [(f.host_time_ns, image_msg(f.image, f.pixel_format, f.exposure_start_ns + span)) for f in frames]
    events = [(p.host_time_ns, packet_msg(p.data, p.seq, p.host_time_ns, width=p.width, height=p.height))
              for p in packets]
    bag = write_bag(tmp_path / "rig_bag", {"/camera/image_raw": (IMAGE, images),
                                           "/event_camera/events": (EVENTS, events)})
    session = tmp_path / "session.mcap"
    assert main(["import", "--bag", str(bag), "--exposure-us", str(rs.exposure_ns / 1000), "--line-time-us",
                 str(rs.line_time_ns / 1000), "--frame-stamp", "end", "--out", str(session)]) == 0
    with SessionReader(session) as s:
        assert [f.exposure_start_ns for f in s.frames()] == [f.exposure_start_ns for f in frames]
    # The same sync as from the rig's own session (the simulator's trigger edges sit where they sit).
    simulate_session(tmp_path / "direct.mcap", RIG, 0.12, truth_per_frame=0)
    syncs = []
    for name in ("session", "direct"):
        assert main(["calibrate", "sync", str(tmp_path / f"{name}.mcap"), "--out", str(tmp_path / f"{name}.json"),
                     "--no-plots"]) == 0
        syncs.append(json.loads((tmp_path / f"{name}.json").read_text())["clock"])
    assert syncs[0] == pytest.approx(syncs[1], abs=1e-3) and syncs[0]["scale"] == pytest.approx(1 - 24e-6, abs=1e-5)
    truth = true_calibration(rig)
    calib = save(truth, tmp_path / "calib.json")
    out = tmp_path / "out"
    assert main(["correct", str(session), "--calib", str(calib), "--out", str(out), "--times", "3",
                 "--frames", "1:3", "--outputs", "png"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert [r["frame"] for r in report["per_frame"]] == [1, 2]
    gains = []
    for record in report["per_frame"]:
        frame = frames[record["frame"]]
        for k, t in enumerate(record["targets_us"]):
            gs = cv2.imread(str(out / "frames" / f"frame{record['frame']:06d}_gs{k:02d}.png"), cv2.IMREAD_GRAYSCALE)
            truth_image = rig.gs_image(int(round(t * 1000)))
            gains.append(psnr(gs / 255.0, truth_image) - psnr(frame.image / 255.0, truth_image))
    assert np.mean(gains) > 1.0, gains


@pytest.mark.parametrize("mode, plugin", [("FILE", StoragePlugin.MCAP), ("MESSAGE", StoragePlugin.SQLITE3)])
def test_zstd_compressed_bags(prophesee_dir, tmp_path, mode, plugin):
    # `ros2 bag record --compression-mode file|message --compression-format zstd`.
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

    bag = tmp_path / "bag"
    writer = Writer(bag, version=8, storage_plugin=plugin)
    writer.set_compression(CompressionMode[mode], CompressionFormat.ZSTD)
    with writer:
        conn = writer.add_connection("/event_camera/events", EVENTS, typestore=STORE)
        for t, msg in _real_packets(prophesee_dir):
            writer.write(conn, t, STORE.serialize_cdr(msg, EVENTS))
    counts = import_session(tmp_path / "s.mcap", bag=bag)
    want = drivers.read_events(prophesee_dir / "event_camera_codecs__evt3_trigger_1280x720.raw")
    np.testing.assert_array_equal(_session_events(tmp_path / "s.mcap")[0], want.cd)
    assert counts["event_packets"] == 105
