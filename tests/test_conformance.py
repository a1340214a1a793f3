"""Every real recording decodes to exactly the values other decoders and their tests report."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from conformance_vectors import VECTORS

import drivers

_PACKED = np.dtype([("x", "<u2"), ("y", "<u2"), ("p", "u1"), ("t", "<i8")])


def _sha256(cd: np.ndarray) -> str:
    packed = np.empty(len(cd), _PACKED)
    for name in _PACKED.names:
        packed[name] = cd[name]
    return hashlib.sha256(packed.tobytes()).hexdigest()


def _tuples(cd: np.ndarray) -> list[tuple[int, int, int, int]]:
    return [(int(e["x"]), int(e["y"]), int(e["p"]), int(e["t"])) for e in cd]


@pytest.mark.parametrize("name", sorted(VECTORS))
def test_file_decodes_to_reference_values(prophesee_dir, name):
    want = VECTORS[name]
    data = drivers.read_events(prophesee_dir / name)
    cd = data.cd
    assert cd.dtype == drivers.EVENT_DTYPE
    assert data.triggers.dtype == drivers.TRIGGER_DTYPE
    assert data.encoding == want["encoding"]
    if "width" in want:
        assert (data.width, data.height) == (want["width"], want["height"])
    assert len(cd) == want["n"]
    assert int((cd["p"] == 1).sum()) == want["on"]
    assert (int(cd["t"].min()), int(cd["t"].max())) == (want["t_min"], want["t_max"])
    assert _tuples(cd[:5]) == want["first"]
    assert _tuples(cd[-1:]) == [want["last"]]
    assert int(cd["t"].sum()) == want["sum_t"]
    assert int(cd["x"].astype(np.int64).sum()) == want["sum_x"]
    assert int(cd["y"].astype(np.int64).sum()) == want["sum_y"]
    assert _sha256(cd) == want["sha256"]
    assert data.dropped == 0 and data.trailing_bytes == 0
    assert len(data.triggers) == want["n_triggers"]


def test_trigger_values_event_camera_codecs(prophesee_dir):
    want = VECTORS["event_camera_codecs__evt3_trigger_1280x720.raw"]
    tr = drivers.read_events(prophesee_dir / "event_camera_codecs__evt3_trigger_1280x720.raw").triggers
    assert [(int(e["p"]), int(e["id"]), int(e["t"])) for e in tr] == want["triggers"]
    assert int(tr["t"].sum()) == want["trigger_sum_t"]


def test_trigger_values_event_camera_py(prophesee_dir):
    name = "event_camera_py__test_events_1_evt3_640x480.raw"
    want = VECTORS[name]
    data = drivers.read_events(prophesee_dir / name)
    tr = data.triggers
    assert int((tr["p"] == 1).sum()) == want["trigger_rising"]
    assert set(tr["id"].tolist()) == want["trigger_ids"]
    assert [(int(e["p"]), int(e["id"]), int(e["t"])) for e in tr[:4]] == want["triggers_head"]
    assert (int(tr[-1]["p"]), int(tr[-1]["id"]), int(tr[-1]["t"])) == want["trigger_last"]
    assert int(tr["t"].sum()) == want["trigger_sum_t"]
    assert int(data.cd["t"].sum()) + int(tr["t"].sum()) == want["sum_time_all"]


def test_event_camera_codecs_decode_until_checksums(prophesee_dir):
    """Upstream decode_until vectors: CD sums of all events strictly before a time (ns there)."""
    cd = drivers.read_events(prophesee_dir / "event_camera_codecs__evt3_trigger_1280x720.raw").cd
    for until_us, (sum_t, sum_x, sum_y, sum_p), last_us in [
        (14252072, (29004181874, 897009, 773502, 1028), 14252063),
        (14251634, (28491115518, 880131, 758865, 1006), 14251630),
        (14252063, (28989929811, 896982, 773451, 1027), 14252047),
    ]:
        part = cd[cd["t"] < until_us]
        got = (int(part["t"].sum()), int(part["x"].astype(np.int64).sum()),
               int(part["y"].astype(np.int64).sum()), int(part["p"].sum()))
        assert got == (sum_t, sum_x, sum_y, sum_p)
        assert int(part["t"][-1]) == last_us


def test_faery_sha3_digests(prophesee_dir):
    """faery's own test digests of the per-field byte streams (t <u8, x <u2, y <u2, on bool)."""
    cd = drivers.read_events(prophesee_dir / "faery__evt2.raw").cd
    digests = {
        "t": hashlib.sha3_224(cd["t"].astype("<u8").tobytes()).hexdigest(),
        "x": hashlib.sha3_224(cd["x"].astype("<u2").tobytes()).hexdigest(),
        "y": hashlib.sha3_224(cd["y"].astype("<u2").tobytes()).hexdigest(),
        "on": hashlib.sha3_224((cd["p"] == 1).tobytes()).hexdigest(),
    }
    assert digests == {
        "t": "9855ba39c1baea316ae623b72466e420df60a7510248391856eb4eaf",
        "x": "93fc6cff19b483fd48ca53345c6c1cf05123681d7b7272a1717e9303",
        "y": "07cfaef58e5fa71ce9910ed5b88fb7e9fcf71e4a8654cc2c4666f1ae",
        "on": "d2b5e9c4047f4c431937b24cd46c8b504e055372b0ded1df77f0ffa1",
    }


def test_legacy_headers_resolve_geometry_from_system_id(prophesee_dir):
    header = drivers.read_raw_header(prophesee_dir / "expelliarmus__evt3_sample.raw")
    assert (header.encoding, header.width, header.height, header.data_offset) == ("EVT3", 1280, 720, 166)
    header = drivers.read_raw_header(prophesee_dir / "expelliarmus__evt2_sample.raw")
    assert (header.encoding, header.width, header.height, header.data_offset) == ("EVT2", 640, 480, 164)
