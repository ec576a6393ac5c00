"""Reading MCAP files and rosbag2 folders: a streaming record reader with CRC checks and salvage.

The reader walks the file once, front to back, never holding more than one chunk in memory. It
checks every CRC the file carries (chunk, data section, summary section). A recording that stops
early (truncated, no footer, no trailing magic) yields the messages that precede the cut and
records a :class:`Damage`; a file that is not MCAP, or whose contents fail a CRC or do not parse,
raises :class:`ItmcdError` naming the file and the byte offset.

Decoders (:func:`decoder_for`): ROS 2 CDR (``cdr`` + ``ros2msg``) via mcap-ros2-support, JSON
(``json``, any or no schema), protobuf via mcap-protobuf-support. A channel none of them can read
raises :class:`Undecodable` with the reason.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import struct
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.records import Channel, Header, Schema

from itmcd_cli.errors import ItmcdError

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_DATA_END = 0x0F

MessageTuple = tuple[Channel, "Schema | None", int, int, bytes]  # channel, schema, log_ns, publish_ns, data


@dataclass
class Damage:
    """Where and how a recording stops early (``kind`` is always ``'truncated'``)."""

    file: str
    offset: int
    detail: str
    messages_before: int = 0
    kind: str = "truncated"

    def note(self) -> dict:
        return {
            "file": self.file,
            "kind": self.kind,
            "at_byte": self.offset,
            "detail": self.detail,
            "messages_salvaged": self.messages_before,
        }


@dataclass
class FileScan:
    """What one pass over a file found: header, schemas, channels, per-channel stats, damage."""

    path: Path
    size: int = 0
    profile: str | None = None
    library: str | None = None
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    stats: dict[int, list[int]] = field(default_factory=dict)  # channel id -> [count, first_ns, last_ns]
    messages: int = 0
    damage: Damage | None = None
    complete: bool = False  # footer and trailing magic seen


def _corrupt(path: Path, offset: int, what: str) -> ItmcdError:
    return ItmcdError(f"corrupt MCAP data at byte {offset}: {what}", where=str(path))


def _decompress(path: Path, offset: int, compression: str, data: bytes, size: int, partial: bool) -> bytes:
    """Decompress a chunk's records; ``partial`` decodes as much of a cut-off chunk as possible."""
    try:
        if compression == "":
            return data
        if compression == "zstd":
            import zstandard

            if partial:
                return zstandard.ZstdDecompressor().decompressobj().decompress(data)
            return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        if compression == "lz4":
            import lz4.frame

            if partial:
                return lz4.frame.LZ4FrameDecompressor().decompress(data)
            return lz4.frame.decompress(data)
    except Exception as exc:  # the compression libraries raise their own types
        if partial:
            return b""
        raise _corrupt(path, offset, f"{compression} chunk does not decompress ({exc})") from None
    raise ItmcdError(f"unsupported chunk compression {compression!r} at byte {offset}", where=str(path))


def _read_record(cls, body: bytes):
    return cls.read(ReadDataStream(BytesIO(body)))


def iter_messages(
    path: Path,
    scan: FileScan,
    wanted: Callable[[Channel], bool],
    progress: Callable[[int], None] | None = None,
) -> Iterator[MessageTuple]:
    """Yield ``(channel, schema, log_ns, publish_ns, data)`` of the wanted channels, in file order.

    Fills ``scan`` as it goes (stats count every channel). Stops early, setting ``scan.damage``, at
    a cut; raises ItmcdError for a file that is not MCAP or is corrupt.
    """
    path = Path(path)
    scan.size = size = path.stat().st_size
    want: dict[int, Channel | None] = {}  # channel id -> channel if wanted, else None
    stats = scan.stats

    def register_channel(ch: Channel, offset: int) -> None:
        if ch.schema_id != 0 and ch.schema_id not in scan.schemas:
            raise _corrupt(path, offset, f"channel {ch.topic!r} refers to unknown schema id {ch.schema_id}")
        if ch.id not in scan.channels:
            scan.channels[ch.id] = ch
        want[ch.id] = ch if wanted(ch) else None

    def records_in(buf: bytes, base: int) -> Iterator[MessageTuple]:
        """Messages inside a chunk's (possibly partial) records; registers schemas and channels."""
        unpack_from = struct.unpack_from
        pos, n = 0, len(buf)
        while pos + 9 <= n:
            op, length = unpack_from("<BQ", buf, pos)
            start = pos + 9
            end = start + length
            if end > n:
                return
            if op == OP_MESSAGE:
                cid, _seq, log_t, pub_t = unpack_from("<HIQQ", buf, start)
                try:
                    ch = want[cid]
                except KeyError:
                    raise _corrupt(path, base, f"message on unknown channel id {cid}") from None
                st = stats.get(cid)
                if st is None:
                    stats[cid] = [1, log_t, log_t]
                else:
                    st[0] += 1
                    if log_t < st[1]:
                        st[1] = log_t
                    elif log_t > st[2]:
                        st[2] = log_t
                scan.messages += 1
                if ch is not None:
                    yield ch, scan.schemas.get(ch.schema_id), log_t, pub_t, buf[start + 22 : end]
            elif op == OP_SCHEMA:
                s = _read_record(Schema, buf[start:end])
                scan.schemas.setdefault(s.id, s)
            elif op == OP_CHANNEL:
                register_channel(_read_record(Channel, buf[start:end]), base)
            pos = end

    with open(path, "rb") as f:
        magic = f.read(8)
        if magic != MAGIC:
            if len(magic) < 8 and MAGIC.startswith(magic) and magic:
                scan.damage = Damage(str(path), len(magic), "file ends inside the leading magic")
                return
            raise ItmcdError("not an MCAP file (no MCAP magic at the start)", where=str(path))
        crc = zlib.crc32(magic)
        pos = 8
        in_data = True
        while True:
            head = f.read(9)
            if len(head) < 9:
                what = "no footer" if in_data else "no footer after the data section"
                scan.damage = Damage(
                    str(path), pos, f"file ends at byte {pos + len(head)} with {what}", scan.messages
                )
                return
            op, length = struct.unpack("<BQ", head)
            if op == 0:
                raise _corrupt(path, pos, "record with opcode 0")
            if length > size - pos - 9:
                body = f.read()
                if op == OP_CHUNK and in_data:
                    yield from _salvage_chunk(path, body, pos, records_in)
                scan.damage = Damage(
                    str(path),
                    pos,
                    f"record at byte {pos} ({length} bytes) runs past the end of the file "
                    f"({size} bytes)"
                    + ("; the cut chunk's complete messages were kept" if op == OP_CHUNK and in_data else ""),
                    scan.messages,
                )
                return
            body = f.read(length)
            if op == OP_DATA_END:
                (expected,) = struct.unpack_from("<I", body, 0)
                if expected != 0 and expected != crc:
                    raise _corrupt(
                        path, pos, f"data section CRC mismatch (expected {expected:08x}, got {crc:08x})"
                    )
                in_data = False
            elif in_data:
                crc = zlib.crc32(body, zlib.crc32(head, crc))
            try:
                if op == OP_MESSAGE and in_data:
                    yield from records_in(head + body, pos)
                elif op == OP_CHUNK and in_data:
                    yield from _chunk_messages(path, body, pos, records_in)
                elif op == OP_SCHEMA:
                    s = _read_record(Schema, body)
                    scan.schemas.setdefault(s.id, s)
                elif op == OP_CHANNEL:
                    ch = _read_record(Channel, body)
                    if ch.id not in scan.channels:
                        register_channel(ch, pos)
                elif op == OP_HEADER:
                    h = _read_record(Header, body)
                    scan.profile, scan.library = h.profile, h.library
                elif op == OP_FOOTER:
                    _check_summary(path, f, pos, body)
                    tail = f.read(8)
                    if tail != MAGIC:
                        if len(tail) < 8 and MAGIC.startswith(tail):
                            scan.damage = Damage(
                                str(path),
                                pos + 9 + length,
                                "no trailing magic after the footer",
                                scan.messages,
                            )
                            return
                        raise _corrupt(path, pos + 9 + length, "bad trailing magic")
                    scan.complete = True
                    return
            except ItmcdError:
                raise
            except (struct.error, UnicodeDecodeError, ValueError, IndexError) as exc:
                raise _corrupt(path, pos, f"record with opcode {op:#04x} does not parse ({exc})") from None
            pos += 9 + length
            if progress is not None:
                progress(pos)


def _chunk_header(body: bytes) -> tuple[int, int, str, int]:
    """``(uncompressed_size, uncompressed_crc, compression, records_offset)`` of a chunk body."""
    _start, _end, usize, ucrc, clen = struct.unpack_from("<QQQII", body, 0)
    compression = body[32 : 32 + clen].decode()
    return usize, ucrc, compression, 32 + clen + 8


def _chunk_messages(path: Path, body: bytes, offset: int, records_in) -> Iterator[MessageTuple]:
    usize, ucrc, compression, at = _chunk_header(body)
    (rlen,) = struct.unpack_from("<Q", body, at - 8)
    if at + rlen > len(body):
        raise _corrupt(path, offset, "chunk records run past the chunk")
    records = _decompress(path, offset, compression, body[at : at + rlen], usize, partial=False)
    if len(records) != usize:
        raise _corrupt(path, offset, f"chunk decompresses to {len(records)} bytes, header says {usize}")
    if ucrc != 0 and zlib.crc32(records) != ucrc:
        raise _corrupt(path, offset, "chunk CRC mismatch")
    yield from records_in(records, offset)


def _salvage_chunk(path: Path, body: bytes, offset: int, records_in) -> Iterator[MessageTuple]:
    """Complete messages at the front of a chunk cut off by the end of the file (no CRC possible)."""
    try:
        _usize, _ucrc, compression, at = _chunk_header(body)
    except (struct.error, UnicodeDecodeError):
        return
    if compression not in ("", "zstd", "lz4"):
        return
    records = _decompress(path, offset, compression, body[at:], 0, partial=True)
    yield from records_in(records, offset)


def _check_summary(path: Path, f, footer_pos: int, body: bytes) -> None:
    """Check the summary CRC (bytes from summary start through the footer's summary_offset_start)."""
    summary_start, _offset_start, summary_crc = struct.unpack_from("<QQI", body, 0)
    if summary_crc == 0 or summary_start == 0:
        return
    here = f.tell()
    end = footer_pos + 9 + 16
    if not 0 < summary_start <= footer_pos:
        raise _corrupt(path, footer_pos, f"footer points at summary start {summary_start}")
    f.seek(summary_start)
    crc = zlib.crc32(f.read(end - summary_start))
    f.seek(here)
    if crc != summary_crc:
        raise _corrupt(path, summary_start, "summary section CRC mismatch")


# ---------------------------------------------------------------- sources: files and rosbag2 folders


def _natural_key(p: Path) -> list:
    return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", p.name)]


def rosbag2_metadata(folder: Path) -> dict | None:
    """The ``rosbag2_bagfile_information`` of a folder's ``metadata.yaml``, None without one."""
    meta = Path(folder) / "metadata.yaml"
    if not meta.is_file():
        return None
    from itmcd_cli.io.files import load_yaml

    doc = load_yaml(meta)
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise ItmcdError("not a rosbag2 metadata file", where=str(meta), field="rosbag2_bagfile_information")
    return info


def source_files(src: Path) -> tuple[str, list[Path]]:
    """``('mcap', [file])`` or ``('rosbag2', [files in order])`` for an .mcap file or a bag folder
    with mcap storage (sqlite3 folders and ROS 1 bags are read by :mod:`itmcd_cli.ingest.bag_source`)."""
    src = Path(src)
    if not src.exists():
        raise ItmcdError("source not found", where=str(src))
    if src.is_file():
        return "mcap", [src]
    info = rosbag2_metadata(src)
    if info is not None:
        storage = info.get("storage_identifier", "mcap")
        if storage != "mcap":
            raise ItmcdError(
                f"storage {storage!r} is not supported (mcap and sqlite3 are)",
                where=str(src / "metadata.yaml"),
                field="storage_identifier",
            )
        rels = info.get("relative_file_paths") or []
        files = []
        for rel in rels:
            p = src / str(rel)
            if not p.is_file():
                raise ItmcdError(f"bag file {rel!r} listed in metadata.yaml is missing", where=str(src))
            files.append(p)
        if files:
            return "rosbag2", files
    files = sorted(src.glob("*.mcap"), key=_natural_key)
    if not files:
        other = (
            "; a folder of .db3 (sqlite3) files needs its metadata.yaml (ros2 bag reindex writes one)"
            if list(src.glob("*.db3"))
            else ""
        )
        raise ItmcdError(f"no .mcap files in this folder{other}", where=str(src))
    return "rosbag2", files


# ---------------------------------------------------------------- decoders


class Undecodable(Exception):
    """A channel whose messages no installed decoder can read; ``str()`` is the reason."""


@dataclass(frozen=True)
class Decoder:
    """``decode(bytes) -> message``; ``style`` 'attr' (ROS 2, protobuf objects) or 'item' (JSON dicts)."""

    kind: str
    style: str
    decode: Callable[[bytes], object]


_DECODERS: dict[tuple, Decoder | Undecodable] = {}


def decoder_for(channel: Channel, schema: Schema | None) -> Decoder:
    """A decoder for the channel's messages, or raise Undecodable with the reason."""
    key = (
        channel.message_encoding,
        schema.encoding if schema else None,
        schema.name if schema else None,
        schema.data if schema else None,
    )
    hit = _DECODERS.get(key)
    if hit is None:
        try:
            hit = _make_decoder(channel, schema)
        except Undecodable as exc:
            hit = exc
        _DECODERS[key] = hit
    if isinstance(hit, Undecodable):
        raise hit
    return hit


def _make_decoder(channel: Channel, schema: Schema | None) -> Decoder:
    enc = channel.message_encoding
    if enc == "json":
        return Decoder("json", "item", json.loads)
    if enc == "cdr":
        if schema is None or schema.encoding != "ros2msg":
            what = schema.encoding if schema else "no schema"
            raise Undecodable(f"CDR with schema encoding {what!r} (only ros2msg is supported)")
        from mcap_ros2.decoder import DecoderFactory

        try:  # the vendored rosidl parser prints to stdout on failure
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                fn = DecoderFactory().decoder_for("cdr", schema)
        except Exception as exc:  # the vendored rosidl parser raises many types
            raise Undecodable(
                f"cannot parse ROS 2 schema {schema.name!r} ({exc.__class__.__name__}: "
                f"{str(exc).splitlines()[0] if str(exc) else ''})"
            ) from None
        if fn is None:
            raise Undecodable(f"cannot parse ROS 2 schema {schema.name!r}")
        return Decoder("ros2", "attr", fn)
    if enc == "protobuf":
        if schema is None or schema.encoding != "protobuf":
            raise Undecodable("protobuf without a protobuf schema")
        from mcap_protobuf.decoder import DecoderFactory as PbFactory

        try:
            fn = PbFactory().decoder_for("protobuf", schema)
        except Exception as exc:
            raise Undecodable(f"cannot load protobuf schema {schema.name!r} ({exc})") from None
        if fn is None:
            raise Undecodable(f"cannot load protobuf schema {schema.name!r}")
        return Decoder("protobuf", "attr", fn)
    raise Undecodable(f"unknown message encoding {enc!r} (supported: cdr, json, protobuf)")
