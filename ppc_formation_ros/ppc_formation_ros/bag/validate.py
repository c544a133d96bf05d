"""The one place that checks a bag before a tool uses it.

Every bag tool (scripts/plot_run.py, replay_bag.py, recover_bag.py, bag_info.py) calls
`open_bag` (recover_bag.py: `locate` and `check_magic`) first. A bag it cannot use raises
`BagError`, whose message is one line naming the file and what is wrong; the front ends turn
it into exit 2 (cli.run_main). What is checked, in order:
- the path: a run directory holding bag/, a bag directory, or a bare .mcap file;
- a bag directory's metadata.yaml: present, YAML, a rosbag2 record, storage mcap, and every
  file it lists present;
- each .mcap: the MCAP magic at its start (else it is not MCAP) and at its end (else it was
  cut short: scripts/recover_bag.py), then a readable summary section whose CRC holds;
- every chunk a tool reads: its CRC (`mcap_reader`, `file_messages`; the data section's in a
  file without chunk indexes), so that a byte changed in a copy is refused, never plotted or
  replayed; `check_messages` (bag_info.py --check) reads them all, and `file_records` is
  what recovery reads with;
- what the tool needs: topics that exist, messages on them, installed message types, or our
  own `ppc_formation` run record (foreign bags have none).
"""
from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import yaml
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Chunk, DataEnd, Message
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

from .writer import RUN_METADATA

MAGIC = b"\x89MCAP0\r\n"
DATA_CRC_FAILED = "the data section's CRC failed"
RECOVER = "scripts/recover_bag.py"
#: what the mcap package raises on bytes that are not what the format says (a damaged record
#: length: OverflowError beyond 2**63, MemoryError where it asks for more than there is; a damaged
#: chunk raised OverflowError out of replay_bag.py and recover_bag.py as a traceback)
#: A chunk whose compressed bytes are damaged: zstandard raises ZstdError, lz4 RuntimeError
try:
    from zstandard import ZstdError
except ImportError:  # no zstd chunk can then be read at all (mcap says so)
    ZstdError = McapError
DECOMPRESS_ERRORS = (ZstdError, RuntimeError)
READ_ERRORS = (McapError, struct.error, EOFError, ValueError, KeyError, IndexError, OSError, OverflowError,
               MemoryError) + DECOMPRESS_ERRORS
#: a Footer record (opcode, length, summary_start, summary_offset_start, summary_crc), then the magic
_FOOTER = struct.Struct("<BQQQI")


class BagError(ValueError):
    """A bag a tool cannot use: `<path>: <what is wrong>`, one line."""

    def __init__(self, path, problem: str):
        super().__init__(f"{path}: {problem}")
        self.path = Path(path)
        self.problem = problem


def damaged(f, exc: Exception) -> BagError:
    """The error for a file whose bytes stop making sense part-way (mcap raised exc)."""
    return BagError(f, f"damaged MCAP ({exc}); recover what it holds with {RECOVER}")


def mcap_reader(fh):
    """The reader every bag tool reads an .mcap with: each chunk's CRC checked as it is read
    (the mcap package checks none by default). A chunk that fails raises CRCValidationError,
    one of READ_ERRORS."""
    return make_reader(fh, validate_crcs=True)


def file_messages(fh, topics=None, log_time_order: bool = True):
    """(schema, channel, message) of an open .mcap, every CRC it carries checked: each chunk's,
    or in a file without chunk indexes the data section's (there mcap's seeking reader falls
    back to a linear reader that checks nothing; this one raises at the data section's end)."""
    reader = mcap_reader(fh)
    summary = reader.get_summary()
    if summary is None or not summary.chunk_indexes:
        fh.seek(0)
        reader = NonSeekingReader(fh, validate_crcs=True)
    return reader.iter_messages(topics=topics, log_time_order=log_time_order)


def file_records(f: Path, fh, skipped: list | None = None, cut: list | None = None):
    """(record, in_chunk) for every record of an open .mcap in file order, each chunk followed
    by the records it holds, with every CRC checked (each chunk's and the data section's).
    Damage raises BagError, but:
    - with `skipped`, a chunk whose CRC fails or whose bytes do not decompress is left out, its
      byte offset appended, and reading goes on where its record length says it ends, so the
      chunks after it are not lost;
    - with `cut`, a record that cannot be read (cut short, garbage lengths) ends the reading,
      its reason appended (DATA_CRC_FAILED when it is the data section's CRC that fails)."""
    def unreadable(exc: Exception, where: str) -> None:
        if cut is None:
            raise damaged(f, exc) from None
        data_end = isinstance(exc, CRCValidationError) and isinstance(exc.record, DataEnd)
        cut.append(DATA_CRC_FAILED if data_end else f"{exc.__class__.__name__} {where}")

    records = iter(StreamReader(fh, skip_magic=False, validate_crcs=True, emit_chunks=True).records)
    while True:
        at = fh.tell()  # where the next record starts (the stream reads no further ahead)
        try:
            rec = next(records)
        except StopIteration:
            return
        except READ_ERRORS as exc:
            return unreadable(exc, f"at byte {fh.tell()}")
        if not isinstance(rec, Chunk):
            yield rec, False
            continue
        try:
            inner = breakup_chunk(rec, validate_crc=True)
        except (CRCValidationError, *DECOMPRESS_ERRORS) as exc:
            if skipped is None:
                raise damaged(f, exc) from None
            skipped.append(at)
            fh.seek(at + 1)
            (length,) = struct.unpack("<Q", fh.read(8))
            if at + 9 + length > f.stat().st_size:  # its length is damaged too: nothing after it can be found
                return unreadable(exc, f"in the chunk at byte {at}, whose length runs past the file's end")
            fh.seek(at + 9 + length)
            continue
        except READ_ERRORS as exc:
            return unreadable(exc, f"in the chunk at byte {at}")
        yield rec, False
        for r in inner:
            yield r, True


@dataclass(frozen=True)
class Bag:
    """A located bag: its directory (or the bare .mcap), its .mcap files in order, and
    metadata.yaml's `rosbag2_bagfile_information` (None for a bare .mcap)."""
    path: Path
    files: tuple[Path, ...]
    info: dict | None = None
    summaries: tuple = ()  # one mcap Summary per file, once checked


def locate(path, metadata: bool = True) -> Bag:
    """The .mcap file(s) of a run directory holding bag/, a bag directory, or a bare .mcap.
    With metadata=False a bag directory's .mcap files are found without metadata.yaml (what
    recovery needs after a hard kill)."""
    p = Path(path)
    if p.is_dir() and (p / "bag").is_dir() and not (p / "metadata.yaml").exists():
        p = p / "bag"
    if not p.exists():
        raise BagError(p, "no such file or directory")
    if p.is_file():
        return Bag(p, (p,))
    meta = p / "metadata.yaml"
    found = sorted(p.glob("*.mcap"))
    if not metadata or not meta.exists():
        if not found:
            other = sorted(x.name for x in p.glob("*.db3"))
            hint = f" (it holds {other[0]}: a sqlite3 bag; convert it with `ros2 bag convert`)" if other else ""
            raise BagError(p, f"not a bag directory: no .mcap file in it{hint}")
        if metadata:
            raise BagError(p, f"no metadata.yaml (was its recorder killed?): rebuild the bag with {RECOVER}, "
                              f"or give the file {found[0].name} itself")
        return Bag(p, tuple(found))
    info = _read_metadata(meta)
    storage = info.get("storage_identifier", "mcap")
    if storage != "mcap":
        raise BagError(meta, f"storage '{storage}': only MCAP bags are read here (convert it with `ros2 bag convert`)")
    names = info.get("relative_file_paths")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise BagError(meta, "relative_file_paths is not a list of file names")
    files = tuple(p / n for n in names)
    for f in files:
        if not f.is_file():
            raise BagError(meta, f"lists {f.name}, which is not in {p}")
    return Bag(p, files, info)


def _read_metadata(meta: Path) -> dict:
    try:
        doc = yaml.safe_load(meta.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise BagError(meta, f"cannot read it ({exc.__class__.__name__})") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise BagError(meta, f"invalid YAML: {problem}{f' (line {mark.line + 1})' if mark else ''}") from None
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise BagError(meta, "not rosbag2 metadata (no 'rosbag2_bagfile_information' mapping)")
    return info


def check_magic(f: Path) -> bool:
    """Raise unless f starts as an MCAP file; return whether it also ends as one (complete)."""
    try:
        with open(f, "rb") as fh:
            head = fh.read(len(MAGIC))
            size = fh.seek(0, 2)
            if size >= 2 * len(MAGIC):
                fh.seek(-len(MAGIC), 2)
            tail = fh.read(len(MAGIC))
    except OSError as exc:
        raise BagError(f, f"cannot read it ({exc.strerror})") from None
    if head != MAGIC:
        raise BagError(f, "not an MCAP file (bad magic)")
    return size >= 2 * len(MAGIC) and tail == MAGIC


def check_file(f: Path):
    """The summary of one complete, readable .mcap (raises BagError)."""
    if not check_magic(f):
        raise BagError(f, f"truncated (no MCAP footer: its writer was killed or the copy is partial); "
                          f"recover what it holds with {RECOVER}")
    try:
        with open(f, "rb") as fh:
            summary = mcap_reader(fh).get_summary()
            crc_holds = summary_crc_holds(fh)
    except READ_ERRORS as exc:
        raise damaged(f, exc) from None
    if summary is None:
        raise BagError(f, f"MCAP without a summary section; rewrite it with {RECOVER}")
    if crc_holds is False:
        raise BagError(f, f"damaged MCAP (its summary section's CRC fails: the topics and counts it lists "
                          f"are not the recorded ones); recover what it holds with {RECOVER}")
    return summary


def summary_crc_holds(fh) -> bool | None:
    """Whether the summary section of a complete .mcap matches its footer's CRC (None: it has
    no summary or no CRC); mcap's readers never check it."""
    size = fh.seek(0, 2)
    if size < 2 * len(MAGIC) + _FOOTER.size:
        return None
    fh.seek(size - len(MAGIC) - _FOOTER.size)
    _, _, start, _, crc = _FOOTER.unpack(fh.read(_FOOTER.size))
    if crc == 0 or start == 0 or start >= size:
        return None
    fh.seek(start)
    return zlib.crc32(fh.read(size - len(MAGIC) - 4 - start)) == crc


def open_bag(path, topics=None, messages: bool = False, types: bool = False, run: bool = False) -> Bag:
    """Locate and check a bag for a tool. topics: the ones it will read (each must be in the bag;
    None: all); messages: they must hold at least one message; types: their message types must
    be installed (to publish them); run: it must carry our `ppc_formation` run record."""
    bag = locate(path)
    summaries = tuple(check_file(f) for f in bag.files)
    bag = Bag(bag.path, bag.files, bag.info, summaries)
    channels = {}
    for s in summaries:
        for ch in s.channels.values():
            schema = s.schemas.get(ch.schema_id)
            channels.setdefault(ch.topic, schema.name if schema is not None else "")
    if run and not has_run_record(bag):
        raise BagError(bag.path, f"not recorded by ppc-formation (no '{RUN_METADATA}' metadata record); "
                                 "replay_bag.py and bag_info.py read any bag")
    wanted = list(channels) if topics is None else list(topics)
    missing = [t for t in wanted if t not in channels]
    if missing:
        raise BagError(bag.path, f"no topic {', '.join(missing)} in it (it has {len(channels)}: "
                                 f"{', '.join(sorted(channels)) or 'none'})")
    if messages:
        counts = statistics(bag).counts
        if not any(counts.get(t, 0) for t in wanted):
            what = "no messages" if topics is None else f"no messages on {', '.join(wanted)}"
            raise BagError(bag.path, f"{what} (valid, but empty)")
    if types:
        from .schema import message_class

        for t in wanted:
            try:
                message_class(channels[t])
            except (ImportError, AttributeError, ValueError):
                raise BagError(bag.path, f"{t} has type '{channels[t]}', which is not installed here; "
                                         "leave it out with --topics") from None
    return bag


@dataclass(frozen=True)
class Stats:
    counts: dict  # topic -> messages
    start_ns: int | None  # smallest log_time (None: no messages)
    end_ns: int | None  # largest log_time


def statistics(bag: Bag) -> Stats:
    """Messages per topic and the log-time span, from the files' Statistics records (from
    reading the files where a writer left Statistics out)."""
    counts: dict[str, int] = {}
    times: list[int] = []
    for f, s in zip(bag.files, bag.summaries):
        for ch in s.channels.values():
            counts.setdefault(ch.topic, 0)
        if s.statistics is not None:
            for cid, n in s.statistics.channel_message_counts.items():
                counts[s.channels[cid].topic] += n
            if s.statistics.message_count:
                times += [s.statistics.message_start_time, s.statistics.message_end_time]
            continue
        try:
            with open(f, "rb") as fh:
                for _, ch, msg in file_messages(fh, log_time_order=False):
                    counts[ch.topic] += 1
                    times.append(msg.log_time)
        except READ_ERRORS as exc:
            raise damaged(f, exc) from None
    return Stats(counts, min(times) if times else None, max(times) if times else None)


@dataclass(frozen=True)
class Checked:
    """What check_messages read and verified."""
    messages: int
    chunks: int
    chunks_with_crc: int  # a chunk CRC of 0 means "none" (rosbags' writer writes 0)
    files: int
    files_with_statistics: int  # the files whose counts were compared
    unchecked_loose: int = 0  # messages outside chunks in files whose data section has no CRC

    def line(self) -> str:
        crc = (f"{self.chunks_with_crc} of {self.chunks} chunks carry a CRC and it holds" if self.chunks
               else "no chunks")
        if self.unchecked_loose:
            crc += f", {self.unchecked_loose} messages outside chunks carry none"
        stats = ("the counts are the summary's" if self.files_with_statistics == self.files
                 else f"the counts compared in {self.files_with_statistics} of {self.files} files "
                      "(the others have no Statistics record)")
        return f"check:     {self.messages} messages read; {crc}; {stats}"


def check_messages(bag: Bag, progress=None, every_s: float = 2.0) -> Checked:
    """Read every record of a checked bag in file order, every CRC checked (the summary's by
    open_bag), and compare the messages per channel with each file's Statistics record: what
    was verified, or BagError for damage or a count that differs (scripts/bag_info.py --check).
    `progress(line)` is called every `every_s` seconds of reading."""
    import time

    total = chunks = with_crc = with_stats = unchecked = 0
    last = time.monotonic()
    for f, s in zip(bag.files, bag.summaries):
        counts = dict.fromkeys(s.channels, 0)
        loose, data_crc = 0, False
        with open(f, "rb") as fh:
            for rec, in_chunk in file_records(f, fh):
                if isinstance(rec, Chunk):
                    chunks += 1
                    with_crc += rec.uncompressed_crc != 0
                elif isinstance(rec, DataEnd):
                    data_crc = rec.data_section_crc != 0
                elif isinstance(rec, Message):
                    counts[rec.channel_id] = counts.get(rec.channel_id, 0) + 1
                    loose += not in_chunk
                    if progress is not None and time.monotonic() - last >= every_s:
                        last = time.monotonic()
                        progress(f"check:     {total + sum(counts.values())} messages read "
                                 f"(in {f.name}, {len(bag.files)} file{'s' if len(bag.files) > 1 else ''})")
        total += sum(counts.values())
        unchecked += 0 if data_crc else loose
        if s.statistics is None:
            continue
        with_stats += 1
        said = s.statistics.channel_message_counts
        wrong = [f"{s.channels[c].topic if c in s.channels else f'channel {c}'} {counts.get(c, 0)} (says {said.get(c, 0)})"
                 for c in sorted(set(counts) | set(said)) if counts.get(c, 0) != said.get(c, 0)]
        if wrong:
            raise BagError(f, f"its messages do not match its statistics: {', '.join(wrong[:4])}"
                              f"{', ...' if len(wrong) > 4 else ''}; recover what it holds with {RECOVER}")
    return Checked(total, chunks, with_crc, len(bag.files), with_stats, unchecked)


def has_run_record(bag: Bag) -> bool:
    """Whether the bag carries our `ppc_formation` run record (foreign bags do not)."""
    return any(ix.name == RUN_METADATA for s in bag.summaries for ix in s.metadata_indexes)
