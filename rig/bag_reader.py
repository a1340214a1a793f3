"""Open a ROS 2 bag, as rosbag2 records it, through `rosbags`: a directory or one .mcap / .db3 file.

A rosbag2 directory holds a metadata.yaml and one or more storage files (split bags, in the
order the yaml lists them). Bags in the wild often have a yaml that the `rosbags` directory
reader refuses (an empty `storage_identifier`, which rosbag2 writes for MCAP bags; a newer
version; a bag copied without its yaml), so each storage file is opened on its own by `rosbags`,
which reads both storages, the storage being told by the file's suffix. The yaml, when there is
one, only gives the file order and the compression; without it the files are taken in split order.

Every failure is one line naming the file: `BagError`.
"""

from __future__ import annotations

import os
import re
import shutil
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from drivers.errors import RigError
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


def _storage_files(path: Path) -> tuple[list[Path], str]:
    """The bag's storage files in order, and its rosbag2 compression mode ("", "file" or "message")."""
    if path.is_file():
        if not path.name.lower().endswith(STORAGE_SUFFIXES):
            raise BagError(f"{path}: not a ROS 2 bag (expected a bag directory, or a .mcap or .db3 file)")
        return [path], ""
    yaml_path = path / "metadata.yaml"
    if not yaml_path.exists():
        files = sorted((p for p in path.iterdir() if p.name.lower().endswith(STORAGE_SUFFIXES)), key=_split_index)
        if not files:
            raise BagError(f"{path}: no metadata.yaml and no .mcap or .db3 file: not a ROS 2 bag directory")
        return files, ""
    from ruamel.yaml import YAML
    from ruamel.yaml.error import YAMLError

    try:
        info = YAML(typ="safe").load(yaml_path.read_text())["rosbag2_bagfile_information"]
        names = [Path(str(p)).name for p in info["relative_file_paths"]]
        mode = str(info.get("compression_mode") or "").lower()
        fmt = str(info.get("compression_format") or "").lower()
    except (OSError, UnicodeDecodeError, YAMLError, KeyError, TypeError) as error:
        raise BagError(f"{yaml_path}: not a readable rosbag2 metadata file ({type(error).__name__}: "
                       f"{str(error).splitlines()[0][:100] if str(error) else ''})") from None
    mode = "" if mode == "none" else mode
    if mode and fmt != "zstd":
        raise BagError(f"{yaml_path}: compression format {fmt!r} is not supported (rosbag2 writes zstd)")
    if not names:
        raise BagError(f"{yaml_path}: the bag lists no storage files")
    files = [path / name for name in names]
    if missing := [f.name for f in files if not f.exists()]:
        raise BagError(f"{path}: storage file(s) {', '.join(missing)} listed in metadata.yaml are missing")
    return files, mode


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
        self.files, self._compression = _storage_files(self.path)
        self._tmp: tempfile.TemporaryDirectory | None = None
        self._readers: list[tuple[Path, object]] = []
        try:
            for file in self.files:
                reader = Reader(self._storage_path(file))
                try:
                    reader.open()
                except Exception as error:  # noqa: BLE001 - rosbags, sqlite and zstd raise many kinds
                    raise _file_error(file, error) from None
                self._readers.append((file, reader))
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
        """(log time ns, deserialized message) of one topic, file after file, in each file's log-time order."""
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


_MAGICS = (messages.MCAP_MAGIC, b"SQLite format 3\x00")


def _file_error(file: Path, error: Exception, where: str = "") -> BagError:
    detail = str(error).splitlines()[0] if str(error) else type(error).__name__
    detail = detail.replace(f"{file}: ", "").replace(str(file), "the file")[:100]
    try:
        with open(file, "rb") as f:
            head = f.read(16)
    except OSError as os_error:
        return BagError(f"{file}: cannot read: {os_error.strerror}")
    # A file that starts as a bag does and still fails is damaged (a recording cut short, a partial copy).
    kind = "truncated or corrupt" if head.startswith(_MAGICS) else "not a ROS 2 bag file (MCAP or sqlite3)"
    # `rig recover` salvages the complete chunks of any ROS 2 MCAP file, a bag's included.
    mcap = head.startswith(_MAGICS[0])
    hint = f"; `rig recover {file} --out fixed.mcap` salvages its complete chunks" if mcap else ""
    return BagError(f"{file}: {kind}{where} ({detail}){hint}")
