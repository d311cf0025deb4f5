"""The drive bus in shared memory: IPC-1 and the world on one machine, no network, no thread.

Why: on Zenoh pub/sub the 1 kHz drive bus costs about 0.55 core before any work is done. Here it
is one small seqlocked file in /dev/shm, mmap'd by both processes, that each side reads and writes
on its own tick: nobody waits for anybody. Pure: no Zenoh, no clock, no sleep.
Layout, seqlock, ownership and the reasons: docs/BUSES.md, "The shared-memory segment".
"""

from __future__ import annotations

import hashlib
import mmap
import os
import struct
from pathlib import Path

from omnilab.robot import Network

MAGIC = b"OMNIDRV\x00"
LAYOUT_VERSION = 1
SLOT_CAPACITY = 240  # bytes of payload: a 16-wheel drive state is 20 + 12 * 16 = 212
READ_RETRIES = 4  # seqlock retries before a read reports "no new sample"
RETRY_EVERY = 100  # reads between attempts to open (or re-check) the segment: 100 ms at 1 kHz

_HEADER = struct.Struct("<8sIIIIQ")  # magic, version, capacity, owner pid, closed, generation
_HEADER_SIZE = 64
_SEQ = struct.Struct("<Q")
_LEN = struct.Struct("<I")
_SLOT_HEAD = 16  # seq u64, length u32, reserved u32
_SLOT_SIZE = _SLOT_HEAD + SLOT_CAPACITY  # 256, a multiple of 64 (one cache line apart)
CMD_SLOT = _HEADER_SIZE
STATE_SLOT = _HEADER_SIZE + _SLOT_SIZE
SEGMENT_SIZE = STATE_SLOT + _SLOT_SIZE
_CLOSED_OFFSET = 20  # the `closed` field inside the header
_GENERATION_OFFSET = 24

SHM_DIR = Path("/dev/shm")


def segment_name(network: Network) -> str:
    """Unique per platform instance: tests run many platforms with one robot_id on other ports."""
    digest = hashlib.sha1(network.world.encode()).hexdigest()[:8]
    return f"omnilab-{network.robot_id}-{digest}-drive"


def segment_path(network: Network, directory: Path | None = None) -> Path:
    """Where the segment lives: /dev/shm (RAM), or the temp directory where there is none."""
    if directory is None:
        directory = SHM_DIR if SHM_DIR.is_dir() else Path(os.environ.get("TMPDIR", "/tmp"))
    return directory / segment_name(network)


class _Segment:
    """One mapped segment: seqlocked slot writes and reads (the writer keeps its own counter)."""

    def __init__(self, fd: int, ino: int):
        self.ino = ino
        self.mm = mmap.mmap(fd, SEGMENT_SIZE)
        self._seq: dict[int, int] = {}  # slot -> this side's counter as the writer
        self._seen: dict[int, int] = {}  # slot -> last even seq taken as the reader
        self.torn_reads = 0

    def valid(self) -> bool:
        magic, version, capacity, _pid, _closed, _gen = _HEADER.unpack_from(self.mm, 0)
        return magic == MAGIC and version == LAYOUT_VERSION and capacity == SLOT_CAPACITY

    @property
    def closed(self) -> bool:
        return bool(_LEN.unpack_from(self.mm, _CLOSED_OFFSET)[0])

    def start_writing(self, slot: int) -> None:
        """Continue the slot's counter (even: a writer killed mid-write left it odd)."""
        seq = _SEQ.unpack_from(self.mm, slot)[0]
        if seq & 1:
            seq += 1
            _SEQ.pack_into(self.mm, slot, seq)
        self._seq[slot] = seq

    def start_reading(self, slot: int) -> None:
        """What is there now is not new: it may be a dead peer's last sample."""
        self._seen[slot] = _SEQ.unpack_from(self.mm, slot)[0] & ~1

    def write(self, slot: int, payload: bytes) -> None:
        n = len(payload)
        if n > SLOT_CAPACITY:
            raise ValueError(f"payload of {n} bytes exceeds the slot's {SLOT_CAPACITY}")
        mm = self.mm
        seq = self._seq[slot] + 1
        _SEQ.pack_into(mm, slot, seq)  # odd: writing
        _LEN.pack_into(mm, slot + 8, n)
        start = slot + _SLOT_HEAD
        mm[start : start + n] = payload
        seq += 1
        _SEQ.pack_into(mm, slot, seq)  # even: consistent
        self._seq[slot] = seq

    def read_new(self, slot: int) -> bytes | None:
        """The slot's payload if a new consistent sample is there, else None (never blocks)."""
        mm = self.mm
        unpack = _SEQ.unpack_from
        for _ in range(READ_RETRIES):
            seq = unpack(mm, slot)[0]
            if seq == self._seen[slot]:
                return None
            if seq & 1:
                continue  # the writer is in the middle of it
            n = _LEN.unpack_from(mm, slot + 8)[0]
            start = slot + _SLOT_HEAD
            data = mm[start : start + min(n, SLOT_CAPACITY)]
            if unpack(mm, slot)[0] == seq:
                self._seen[slot] = seq
                return data
        self.torn_reads += 1
        return None

    def close(self) -> None:
        self.mm.close()


def _init_header(mm: mmap.mmap, generation: int) -> None:
    _HEADER.pack_into(mm, 0, MAGIC, LAYOUT_VERSION, SLOT_CAPACITY, os.getpid(), 0, generation)


def _pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # someone else's live process
    return True


def sweep_stale(directory: Path, keep: Path | None = None) -> list[Path]:
    """Unlink drive segments whose owner (a world) is dead: killed runs on other ports.

    A SIGKILLed world cannot unlink its segment, and tests start worlds on fresh ports, so
    without this /dev/shm fills with one 4 KiB page per killed run. Only files of our layout with
    a dead owner pid go; `keep` (the caller's own name) is left for the in-place takeover.
    """
    removed: list[Path] = []
    for path in directory.glob("omnilab-*-drive"):
        if keep is not None and path == keep:
            continue
        try:
            with open(path, "rb") as f:
                head = f.read(_HEADER.size)
            if len(head) < _HEADER.size:
                continue
            magic, version, _cap, pid, _closed, _gen = _HEADER.unpack(head)
            if magic != MAGIC or version != LAYOUT_VERSION or _pid_alive(pid):
                continue
            path.unlink()
            removed.append(path)
        except OSError:
            continue  # gone meanwhile, or not ours to read
    return removed


class ShmDriveOwner:
    """The world's end: creates (or re-initialises) the segment, reads `cmd`, writes `state`."""

    def __init__(self, path: Path):
        self.path = path
        self.reinitialised = ""  # "", "in place" or "replaced": what start found
        self.swept = sweep_stale(path.parent, keep=path)  # killed runs' segments
        fd = self._open_or_create()
        try:
            self._seg = _Segment(fd, os.fstat(fd).st_ino)
        finally:
            os.close(fd)
        self._seg.start_writing(STATE_SLOT)
        self._seg.start_reading(CMD_SLOT)
        self._closed = False

    def _open_or_create(self) -> int:
        try:
            fd = os.open(self.path, os.O_RDWR)
        except FileNotFoundError:
            return self._create()
        try:
            if os.fstat(fd).st_size == SEGMENT_SIZE:
                with mmap.mmap(fd, SEGMENT_SIZE) as mm:
                    magic, version, capacity, _pid, _closed, gen = _HEADER.unpack_from(mm, 0)
                    if (magic, version, capacity) == (MAGIC, LAYOUT_VERSION, SLOT_CAPACITY):
                        # A killed run's segment of our layout: take it over in place, so an
                        # IPC-1 that still maps it sees the new world without reopening.
                        _init_header(mm, gen + 1)
                        self.reinitialised = "in place"
                        return fd
        except BaseException:
            os.close(fd)
            raise
        os.close(fd)
        self.reinitialised = "replaced"
        return self._create()

    def _create(self) -> int:
        """A complete segment under a temporary name, renamed into place (appears whole)."""
        tmp = self.path.with_name(f"{self.path.name}.{os.getpid()}.tmp")
        fd = os.open(tmp, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            os.ftruncate(fd, SEGMENT_SIZE)
            with mmap.mmap(fd, SEGMENT_SIZE) as mm:
                _init_header(mm, 1)
            os.replace(tmp, self.path)
        except BaseException:
            os.close(fd)
            tmp.unlink(missing_ok=True)
            raise
        return fd

    @property
    def torn_reads(self) -> int:
        return self._seg.torn_reads

    def latest_command(self) -> bytes | None:
        """The newest drive command payload since the last call, or None."""
        return self._seg.read_new(CMD_SLOT)

    def publish_state(self, payload: bytes) -> None:
        self._seg.write(STATE_SLOT, payload)

    def close(self) -> None:
        """Mark closed (a mapped user then reopens), unlink, unmap; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        _LEN.pack_into(self._seg.mm, _CLOSED_OFFSET, 1)
        try:
            if os.stat(self.path).st_ino == self._seg.ino:  # never unlink a successor's segment
                self.path.unlink()
        except FileNotFoundError:
            pass
        self._seg.close()


class ShmDriveUser:
    """IPC-1's end: writes `cmd`, reads `state`; opens the segment when it appears."""

    def __init__(self, path: Path, *, retry_every: int = RETRY_EVERY):
        self.path = path
        self.retry_every = retry_every
        self._seg: _Segment | None = None
        self._quiet = 0  # reads since the last new sample (or the last open attempt)
        self.opens = 0  # segments mapped so far (a world restart that replaces it: +1)
        self.dropped_writes = 0  # commands sent while no segment was mapped
        self._torn_before = 0
        self._try_open()

    @property
    def connected(self) -> bool:
        return self._seg is not None

    @property
    def torn_reads(self) -> int:
        return self._torn_before + (self._seg.torn_reads if self._seg is not None else 0)

    def _try_open(self) -> None:
        try:
            fd = os.open(self.path, os.O_RDWR)
        except OSError:
            return
        try:
            st = os.fstat(fd)
            if st.st_size != SEGMENT_SIZE:
                return  # not ours, or not complete
            seg = _Segment(fd, st.st_ino)
        finally:
            os.close(fd)
        if not seg.valid() or seg.closed:
            seg.close()
            return
        seg.start_writing(CMD_SLOT)
        seg.start_reading(STATE_SLOT)
        self._seg = seg
        self.opens += 1

    def _drop(self) -> None:
        if self._seg is not None:
            self._torn_before += self._seg.torn_reads
            self._seg.close()
            self._seg = None

    def _replaced(self, seg: _Segment) -> bool:
        """Closed by its owner, or a different file under the name now (a new world)."""
        if seg.closed:
            return True
        try:
            return os.stat(self.path).st_ino != seg.ino
        except FileNotFoundError:
            return True

    def latest_state(self) -> bytes | None:
        """The newest drive state payload since the last call, or None (never blocks)."""
        seg = self._seg
        if seg is not None:
            data = seg.read_new(STATE_SLOT)
            if data is not None:
                self._quiet = 0
                return data
        self._quiet += 1
        if self._quiet >= self.retry_every:
            self._quiet = 0
            if seg is not None and self._replaced(seg):
                self._drop()
            if self._seg is None:
                self._try_open()
        return None

    def send_command(self, payload: bytes) -> None:
        if self._seg is None:
            self.dropped_writes += 1
            return
        self._seg.write(CMD_SLOT, payload)

    def close(self) -> None:
        self._drop()
