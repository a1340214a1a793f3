"""Open a ROS 2 bag, as rosbag2 records it, through `rosbags`: a directory or one .mcap / .db3 file.

A rosbag2 directory holds a metadata.yaml and one or more storage files (split bags, in the
order the yaml lists them). Bags in the wild often have a yaml that the `rosbags` directory
reader refuses (an empty `storage_identifier`, which rosbag2 writes for MCAP bags; a newer
version; a bag copied without its yaml), so each storage file is opened on its own by `rosbags`,
which reads both storages, the storage being told by the file's suffix. The yaml, when there is
one, gives the file order, the compression and how many messages each topic holds; without it the
files are taken in split order. A storage file given on its own is read without the yaml.

What a bag lists is checked against what is read: a .db3 first passes SQLite's own check, and each
topic's messages read are compared with the counts the storage lists (a .db3's `messages` table,
an MCAP summary's statistics) and the yaml's. Every failure is one line naming the file: `BagError`.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import sqlite3
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from drivers.errors import RigError, first_line
from drivers.session import messages

__all__ = ["Bag", "BagError", "BagTopic"]

STORAGE_SUFFIXES = (".mcap", ".db3")


def _zstd():  # noqa: ANN202 - the zstd module
    """The standard library's `compression.zstd` (Python 3.14+), else its backport (a declared dependency)."""
    if sys.version_info >= (3, 14):
        from compression import zstd
    else:
        from backports import zstd
    return zstd


class BagError(RigError):
    """A bag that cannot be read (one line, naming the file)."""


@dataclass(frozen=True)
class BagTopic:
    name: str
    msgtype: str
    count: int


def _split_index(path: Path) -> tuple[int, str]:
    # rosbag2 names split files NAME_0.mcap, NAME_1.mcap, ...: sort by that number, not as text.
    match = re.search(r"_(\d+)$", path.name.split(".")[0])
    return (int(match.group(1)) if match else -1, path.name)


def _storage_files(path: Path) -> tuple[list[Path], str, dict[str, int]]:
    """The bag's storage files in order, its rosbag2 compression mode ("", "file" or "message"), and the
    messages per topic its metadata.yaml lists (empty without one)."""
    if path.is_file():
        if not path.name.lower().endswith(STORAGE_SUFFIXES):
            raise BagError(f"{path}: not a ROS 2 bag (expected a bag directory, or a .mcap or .db3 file)")
        return [path], "", {}
    yaml_path = path / "metadata.yaml"
    if not yaml_path.exists():
        files = sorted((p for p in path.iterdir() if p.name.lower().endswith(STORAGE_SUFFIXES)), key=_split_index)
        if not files:
            raise BagError(f"{path}: no metadata.yaml and no .mcap or .db3 file: not a ROS 2 bag directory")
        return files, "", {}
    from ruamel.yaml import YAML
    from ruamel.yaml.error import YAMLError

    try:
        info = YAML(typ="safe").load(yaml_path.read_text())["rosbag2_bagfile_information"]
        names = [Path(str(p)).name for p in info["relative_file_paths"]]
        mode = str(info.get("compression_mode") or "").lower()
        fmt = str(info.get("compression_format") or "").lower()
        counts = _yaml_counts(info)
    except (OSError, UnicodeDecodeError, YAMLError, KeyError, TypeError, ValueError) as error:
        raise BagError(f"{yaml_path}: not a readable rosbag2 metadata file "
                       f"({first_line(error, 100, typed=True)})") from None
    mode = "" if mode == "none" else mode
    if mode and fmt != "zstd":
        raise BagError(f"{yaml_path}: compression format {fmt!r} is not supported (rosbag2 writes zstd)")
    if not names:
        raise BagError(f"{yaml_path}: the bag lists no storage files")
    files = [path / name for name in names]
    if missing := [f.name for f in files if not f.exists()]:
        raise BagError(f"{path}: storage file(s) {', '.join(missing)} listed in metadata.yaml are missing")
    return files, mode, counts


def _yaml_counts(info: dict) -> dict[str, int]:
    """Messages per topic as metadata.yaml lists them (`topics_with_message_count`), where it does."""
    counts: dict[str, int] = {}
    for entry in info.get("topics_with_message_count") or []:
        if entry.get("message_count") is not None:
            name = str(entry["topic_metadata"]["name"])
            counts[name] = counts.get(name, 0) + int(entry["message_count"])
    return counts


def _sqlite_counts(storage: Path, file: Path) -> dict[str, int]:
    """Messages per topic in a .db3's `messages` table, once SQLite's own check finds the database sound.

    `integrity_check`, not `quick_check`: quick_check skips matching the index to the table, and rosbags reads the
    messages through the timestamp index. Of the 32768 one-bit flips of the sample bag's index page, 9967 pass
    quick_check, and 8007 of those change what rosbags reads (another row, another time) without an error; all
    fail integrity_check. Measured (file in the page cache): 1.4-7.8 ms on the sample bag, either check; 1.7-3.4 s on
    a 2.1 GB bag of 252 k event packets (quick_check 1.8-2.8 s); 4.6-6.1 s on a 1.2 GB bag of 5 M small messages
    (quick_check 2.2-3.6 s). Importing either takes minutes, and from a cold disk reading the file dominates both.
    """
    # Never write to the user's bag: read-only, and immutable as rosbags opens it (so the counts are of what it
    # reads), as `mode=ro` alone creates a -shm file beside a database in WAL mode.
    uri = f"{storage.resolve().as_uri()}?mode=ro&immutable=1"
    try:
        with contextlib.closing(sqlite3.connect(uri, uri=True)) as db:
            verdict = db.execute("PRAGMA integrity_check(1)").fetchone()[0]
            if verdict != "ok":
                # SQLite heads its report with a "*** in database main ***" line: keep what it found.
                found = "; ".join(line for line in verdict.splitlines() if not line.startswith("***"))
                raise BagError(f"{file}: truncated or corrupt (SQLite's integrity check: {found[:100]})")
            names = dict(db.execute("SELECT id, name FROM topics"))
            counts: dict[str, int] = {}
            orphans = 0
            for topic_id, n in db.execute("SELECT topic_id, count(*) FROM messages GROUP BY topic_id"):
                if topic_id in names:
                    counts[names[topic_id]] = counts.get(names[topic_id], 0) + n
                else:
                    orphans += n
    except sqlite3.Error as error:
        raise BagError(f"{file}: truncated or corrupt (SQLite cannot check it: {first_line(error, 100)})") from None
    # rosbag2 removes a topic only when it fails to subscribe, before any message: a row naming no topic is a
    # damaged one (SQLite's check passes a flipped topic_id), and no reader finds it on any topic.
    if orphans:
        raise BagError(f"{file}: truncated or corrupt ({orphans} messages in its messages table name no topic "
                       "of its topics table)")
    return counts


_JOURNAL_MAGIC = bytes.fromhex("d9d505f920a163d7")  # a rollback journal's header; zeroed once it is done with


def _check_closed(storage: Path, file: Path) -> None:
    """A .db3 whose recorder did not close it (still recording, or stopped short) may hold messages outside it."""
    for suffix in ("-wal", "-journal"):
        side = storage.with_name(storage.name + suffix)
        try:
            with open(side, "rb") as f:
                head = f.read(8)
        except OSError:
            continue
        # Write-ahead-log frames (messages rosbags, opening the file alone, does not read) or a hot journal.
        if head and (suffix == "-wal" or head == _JOURNAL_MAGIC):
            raise BagError(f"{file}: {side.name} lies beside it, not yet applied (the recorder did not close the "
                           f"database): open the bag once with sqlite3 (`sqlite3 {file} .tables`) to apply it")


def _mcap_counts(storage: Path, file: Path) -> dict[str, int] | None:
    """Messages per topic as the MCAP summary's statistics list them; None where it lists none per channel."""
    from mcap.reader import make_reader

    try:
        with open(storage, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception as error:  # noqa: BLE001 - the mcap library raises many kinds on a damaged summary
        raise _file_error(file, error) from None
    statistics = summary.statistics if summary is not None else None
    # A writer may count messages without filling the per-channel map: then there is nothing per topic to hold to.
    if statistics is None or sum(statistics.channel_message_counts.values()) != statistics.message_count:
        return None
    counts: dict[str, int] = {}
    for channel_id, n in statistics.channel_message_counts.items():
        if channel := summary.channels.get(channel_id):
            counts[channel.topic] = counts.get(channel.topic, 0) + n
    return counts


@dataclass(frozen=True)
class _Listing:
    """What one storage file says it holds: messages per topic (a topic not named holds none), and where it says so."""

    counts: dict[str, int]
    source: str


def _listing(storage: Path, file: Path) -> _Listing | None:
    """What the storage file itself lists (`storage` is `file`, decompressed if need be); None if it lists nothing."""
    if storage.name.lower().endswith(".db3"):
        _check_closed(storage, file)
        return _Listing(_sqlite_counts(storage, file), "its messages table counts")
    counts = _mcap_counts(storage, file)
    return _Listing(counts, "its summary's statistics count") if counts is not None else None


# Policy for a topic whose messages read differ from what the bag lists (a storage file, or its metadata.yaml): the
# import stops with one line, as for a truncated or corrupt file, rather than importing what could be read and saying
# so. Which messages are missing cannot be told here (rosbags skips them without a word), a session with a hole in it
# would go on into calibration and correction, and scripts look at the exit status, not at what is printed. Salvage
# is a step of its own that states its losses (`rig recover` for MCAP). The same for both storages, and for a
# surplus: a listing wrong about what was recorded is damage too.
def _check_file_count(file: Path, topic: str, read: int, listing: _Listing | None) -> None:
    if listing is not None and read != (listed := listing.counts.get(topic, 0)):
        raise BagError(f"{file}: read {read} messages on {topic}, but {listing.source} {listed}: "
                       f"the file is damaged{_recover_hint(file)}")


def _register_types(connections) -> object:
    """A typestore with the standard ROS 2 types, EventPacket, and every definition the bag carries.

    The bag's own definitions win. Older sqlite3 bags store none, so EventPacket (from the
    event_camera_msgs package) is always added.
    """
    from rosbags.interfaces import MessageDefinitionFormat
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

    types = dict(get_typestore(Stores.ROS2_HUMBLE).fielddefs)
    for name, text in messages.MSGDEFS.items():
        types.update(get_types_from_msg(text.split("=" * 80)[0], name))
    for conn in connections:
        try:
            if conn.msgdef.format == MessageDefinitionFormat.MSG and conn.msgdef.data:
                types.update(get_types_from_msg(conn.msgdef.data, conn.msgtype))
            elif conn.msgdef.format == MessageDefinitionFormat.IDL and conn.msgdef.data:
                separator = "=" * 80 + "\n"
                for part in conn.msgdef.data.split(separator):
                    if part.strip():
                        types.update(get_types_from_idl(part.split("\n", 1)[1] if part.startswith("IDL: ") else part))
        except Exception:  # noqa: BLE001, S112 - a definition we cannot parse: the built-in one stands
            continue
    store = get_typestore(Stores.EMPTY)
    store.register(types)
    return store


class Bag:
    """An open ROS 2 bag. Use as a context manager; `messages(topic)` yields (log time ns, message)."""

    def __init__(self, path: str | os.PathLike) -> None:
        from rosbags.rosbag2 import Reader

        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"{self.path}: no such file or directory")
        self.files, self._compression, self._yaml_counts = _storage_files(self.path)
        self._tmp: tempfile.TemporaryDirectory | None = None
        self._readers: list[tuple[Path, object]] = []
        self._listings: dict[Path, _Listing | None] = {}
        try:
            for file in self.files:
                storage = self._storage_path(file)
                reader = Reader(storage)
                try:
                    reader.open()
                except Exception as error:  # noqa: BLE001 - rosbags, sqlite and zstd raise many kinds
                    raise _file_error(file, error) from None
                self._readers.append((file, reader))
                self._listings[file] = _listing(storage, file)
        except BaseException:
            self.close()
            raise
        self.typestore = _register_types([c for _, r in self._readers for c in r.connections])

    def _storage_path(self, file: Path) -> Path:
        if self._compression != "file":
            return file
        # rosbag2's file compression: NAME_0.mcap.zstd holds NAME_0.mcap; rosbags reads it uncompressed.
        zstd = _zstd()
        self._tmp = self._tmp or tempfile.TemporaryDirectory(prefix="rig-bag-")
        target = Path(self._tmp.name) / (file.name[:-5] if file.name.endswith(".zstd") else file.name)
        try:
            with open(file, "rb") as raw, zstd.open(raw, "rb") as src, open(target, "wb") as dst:
                shutil.copyfileobj(src, dst)
        except (OSError, zstd.ZstdError) as error:
            raise BagError(f"{file}: cannot decompress ({error})") from None
        return target

    def close(self) -> None:
        for _, reader in self._readers:
            try:
                reader.close()
            except Exception:  # noqa: BLE001, S110 - closing a broken file must not hide the first error
                pass
        self._readers = []
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> Bag:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def topics(self) -> dict[str, BagTopic]:
        """Topics over all storage files, with their message counts."""
        out: dict[str, BagTopic] = {}
        for _, reader in self._readers:
            for conn in reader.connections:
                old = out.get(conn.topic)
                out[conn.topic] = BagTopic(conn.topic, conn.msgtype, conn.msgcount + (old.count if old else 0))
        return out

    def find_topic(self, msgtypes: tuple[str, ...], wanted: str | None, what: str, flag: str) -> str | None:
        """The one topic of these types (or `wanted`), None if there is none; a one-line error if ambiguous."""
        topics = self.topics()
        candidates = sorted(t.name for t in topics.values() if t.msgtype in msgtypes)
        if wanted is not None:
            if wanted not in topics:
                raise BagError(f"{self.path}: no topic {wanted!r}; {what} topics here: "
                               f"{', '.join(candidates) or 'none'}")
            if topics[wanted].msgtype not in msgtypes:
                raise BagError(f"{self.path}: topic {wanted!r} is {topics[wanted].msgtype}, not "
                               f"{' or '.join(msgtypes)}")
            return wanted
        if len(candidates) > 1:
            raise BagError(f"{self.path}: several {what} topics ({', '.join(candidates)}): choose one with {flag}")
        return candidates[0] if candidates else None

    def messages(self, topic: str) -> Iterator[tuple[int, object]]:
        """(log time ns, deserialized message) of one topic, file after file, in each file's log-time order.

        Read to the end, the messages are counted against what each storage file and the yaml list."""
        if None not in (listings := [self._listings[file] for file in self.files]):  # known before reading
            self._check_yaml(topic, sum(listing.counts.get(topic, 0) for listing in listings), "are in its files")
        total = 0
        for file, reader in self._readers:
            conns = [c for c in reader.connections if c.topic == topic]
            if not conns:
                continue
            index = 0
            try:
                for conn, log_ns, raw in reader.messages(connections=conns):
                    data = raw
                    if self._compression == "message":
                        data = _zstd().decompress(raw)
                    try:
                        msg = self.typestore.deserialize_cdr(data, conn.msgtype)
                    except Exception as error:  # noqa: BLE001 - a message that does not parse is the file's fault
                        raise BagError(f"{file}: message {index} on {topic} is not a valid {conn.msgtype} "
                                       f"({type(error).__name__})") from None
                    index += 1
                    yield int(log_ns), msg
            except BagError:
                raise
            except Exception as error:  # noqa: BLE001 - truncation makes rosbags/sqlite raise many kinds
                raise _file_error(file, error, f" after {index} messages on {topic}") from None
            _check_file_count(file, topic, index, self._listings[file])
            total += index
        self._check_yaml(topic, total, "were read")

    def _check_yaml(self, topic: str, found: int, how: str) -> None:
        listed = self._yaml_counts.get(topic)
        if listed is not None and found != listed:
            # A storage file is read on its own, without the yaml: the way out of a wrong one.
            alone = f"; {self.files[0]} alone is read without it" if len(self.files) == 1 else ""
            raise BagError(f"{self.path / 'metadata.yaml'}: lists {listed} messages on {topic}, but {found} {how}: "
                           f"the bag is damaged, or the yaml is wrong{alone}")


_MAGICS = (messages.MCAP_MAGIC, b"SQLite format 3\x00")


def _file_error(file: Path, error: Exception, where: str = "") -> BagError:
    detail = first_line(error)
    detail = detail.replace(f"{file}: ", "").replace(str(file), "the file")[:100]
    try:
        with open(file, "rb") as f:
            head = f.read(16)
    except OSError as os_error:
        return BagError(f"{file}: cannot read: {os_error.strerror}")
    # A file that starts as a bag does and still fails is damaged (a recording cut short, a partial copy).
    kind = "truncated or corrupt" if head.startswith(_MAGICS) else "not a ROS 2 bag file (MCAP or sqlite3)"
    return BagError(f"{file}: {kind}{where} ({detail}){_recover_hint(file, head)}")


def _recover_hint(file: Path, head: bytes | None = None) -> str:
    # `rig recover` salvages the complete chunks of any ROS 2 MCAP file, a bag's included.
    if head is None:
        try:
            with open(file, "rb") as f:
                head = f.read(16)
        except OSError:
            return ""
    mcap = head.startswith(_MAGICS[0])
    return f"; `rig recover {file} --out fixed.mcap` salvages its complete chunks" if mcap else ""
