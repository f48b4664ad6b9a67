"""The loggers of the field beside metrics.csv: TensorBoard event files (`[log] tensorboard = true`, or
`train --tensorboard`).

    tensorboard --logdir runs/        # every run of a sweep, one curve per run and learner

Each learner of a run writes RUN_DIR/tensorboard/<learner>/events.out.tfevents.uavbs: one event per episode, its step
the episode, holding the values of every name in METRICS, the learner's loss among them: its metrics.csv row, as
float32. The file follows the rows: written with them chunk by chunk (`LearnerRun.train`), flushed before each
checkpoint, and cut back to the checkpoints where metrics.csv is (on resume, `reconcile`, and on a rewind), so a
resumed run holds each step once. A run without a logger writes nothing of this (`open_log` gives `NO_LOG`).

Why the events are encoded here: TensorBoard's Python writer builds a protobuf message per value and checksums each
record in pure Python (0.4 us a byte: tens of us for an episode's 164 bytes, where a table trains an episode in
about 4 us). A chunk's rows are encoded at once with numpy instead (`encode`, 0.7 us an episode here: the Event
layout of TensorBoard's event.proto and summary.proto, checksummed as TFRecord frames them), each writer first checking that encoding against TensorBoard's
own serialiser (`tensorboard.compat.proto`), which writes the file instead if the two ever differ; numpy only (no
compiled code: nothing for numba's cache). TensorBoard is needed for that and to read the files: the `log` extra
(pip install 'uavbs-marl[log]').
"""

from __future__ import annotations

import functools
import os
import struct
import sys
import time
from pathlib import Path

import numpy as np

from .agents.learner import METRICS
from .validation import ConfigError

DIR = "tensorboard"  # RUN_DIR/tensorboard/<learner>/
EVENTS = "events.out.tfevents.uavbs"  # TensorBoard reads every file whose name holds "tfevents"
BLOCK = 4096  # rows encoded at once
INSTALL = "pip install 'uavbs-marl[log]' (the tensorboard package)"


def check(log) -> None:
    """Refuse a logger whose package is missing: one line naming the key and what to install, before anything runs.
    `log`: the config's LogConfig."""
    if log.tensorboard:
        try:
            proto()
        except ImportError as err:
            raise ConfigError("log.tensorboard", True, f"needs TensorBoard, which does not import here ({err}): "
                                                       f"{INSTALL}, or set it false") from None


def proto():
    """TensorBoard's Event and Summary messages (ImportError without the package)."""
    from tensorboard.compat.proto import event_pb2, summary_pb2

    return event_pb2.Event, summary_pb2.Summary


def events_path(run_dir: Path, kind: str) -> Path:
    return Path(run_dir) / DIR / kind / EVENTS


# --------------------------------------------------------------------------------------------------
# TFRecord frames and the Event encoding


def _crc_table() -> np.ndarray:
    poly = 0x82F63B78  # CRC-32C (Castagnoli), reflected: what TFRecord checksums with
    table = np.arange(256, dtype=np.uint32)
    for _ in range(8):
        table = np.where(table & 1, (table >> 1) ^ np.uint32(poly), table >> 1).astype(np.uint32)
    return table


CRC_TABLE = _crc_table()


def masked_crc(rows: np.ndarray) -> np.ndarray:
    """TFRecord's masked CRC-32C of each row of a uint8 array [n, L]: the rows side by side, a byte column at a
    time (about 0.5 ns a byte at a block's 4096 rows, where TensorBoard's pure-Python CRC takes 0.4 us)."""
    rows = np.asarray(rows, dtype=np.uint8)
    crc = np.full(rows.shape[0], 0xFFFFFFFF, dtype=np.uint32)
    for j in range(rows.shape[1]):
        crc = CRC_TABLE[(crc ^ rows[:, j]) & np.uint32(0xFF)] ^ (crc >> np.uint32(8))
    crc ^= np.uint32(0xFFFFFFFF)
    return (((crc >> np.uint32(15)) | (crc << np.uint32(17))) + np.uint32(0xA282EAD8)).astype("<u4")


def frame(data: np.ndarray) -> bytes:
    """TFRecord records of rows of equal length: length, its CRC, the data, its CRC."""
    n, length = data.shape
    header = np.frombuffer(struct.pack("<Q", length), dtype=np.uint8)
    out = np.empty((n, 16 + length), dtype=np.uint8)
    out[:, :8] = header
    out[:, 8:12] = masked_crc(header[None, :]).view(np.uint8)
    out[:, 12:12 + length] = data
    out[:, 12 + length:] = masked_crc(data).view(np.uint8).reshape(n, 4)
    return out.tobytes()


def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        low, value = value & 0x7F, value >> 7
        out.append(low | (0x80 if value else 0))
        if not value:
            return bytes(out)


@functools.cache
def _summary_layout(tags: tuple[str, ...]) -> tuple[bytes, tuple[int, ...]]:
    """Event field 5 (summary) with every simple_value 0.0, and where each value's 4 bytes are in it."""
    body, offsets = bytearray(), []
    for tag in tags:
        name = tag.encode()
        value = b"\x0a" + _varint(len(name)) + name + b"\x15"  # Value: tag = 1 (string), simple_value = 2 (float)
        entry = b"\x0a" + _varint(len(value) + 4)  # Summary: value = 1 (repeated message)
        offsets.append(len(body) + len(entry) + len(value))
        body += entry + value + bytes(4)
    head = b"\x2a" + _varint(len(body))  # Event: summary = 5
    return head + bytes(body), tuple(len(head) + o for o in offsets)


def encode(steps: np.ndarray, wall_times: np.ndarray, values: np.ndarray, tags: tuple[str, ...]) -> bytes:
    """The framed Events of consecutive rows: step, wall_time and one float32 simple_value per tag (values [n, tags]).
    Byte for byte what TensorBoard's serialiser writes: fields in number order, a step of 0 left out (proto3)."""
    tail, offsets = _summary_layout(tags)
    steps = np.asarray(steps, dtype=np.int64)
    # a varint of k bytes holds steps below 128**k (a step of 0 takes none); steps rise, so each k is one run of rows
    sizes = sum((steps >= 128**j).astype(np.int64) for j in range(9))
    out = []
    for k in np.unique(sizes):
        rows = np.flatnonzero(sizes == k)
        n, head = len(rows), 9 + (1 + int(k) if k else 0)
        data = np.empty((n, head + len(tail)), dtype=np.uint8)
        data[:, 0] = 0x09  # wall_time = 1 (double)
        data[:, 1:9] = np.asarray(wall_times, dtype="<f8")[rows].view(np.uint8).reshape(n, 8)
        if k:
            data[:, 9] = 0x10  # step = 2 (varint)
            s = steps[rows]
            for j in range(int(k)):
                data[:, 10 + j] = ((s >> (7 * j)) & 0x7F) | (0x80 if j < k - 1 else 0)
        data[:, head:] = np.frombuffer(tail, dtype=np.uint8)
        v = np.ascontiguousarray(np.asarray(values, dtype="<f4")[rows]).view(np.uint8).reshape(n, len(tags), 4)
        for i, off in enumerate(offsets):
            data[:, head + off:head + off + 4] = v[:, i]
        out.append(frame(data))
    return b"".join(out)


def encode_with_tensorboard(steps, wall_times, values, tags: tuple[str, ...]) -> bytes:
    """The same records through TensorBoard's own Event message (the reference `encode` is checked against)."""
    event_cls, summary_cls = proto()
    out = []
    for step, wall, row in zip(steps, wall_times, np.asarray(values, dtype=np.float64)):
        event = event_cls(step=int(step), wall_time=float(wall), summary=summary_cls(
            value=[summary_cls.Value(tag=t, simple_value=float(x)) for t, x in zip(tags, row)]))
        out.append(frame(np.frombuffer(event.SerializeToString(), dtype=np.uint8)[None, :]))
    return b"".join(out)


@functools.cache
def encoder(tags: tuple[str, ...]):
    """`encode`, once it writes what TensorBoard's serialiser does for a sample of steps and values; else that
    serialiser (slower, never wrong)."""
    steps = np.array([0, 1, 127, 128, 16_383, 16_384, 2**40])
    values = np.linspace(-3.5, 1e6, len(steps) * len(tags)).reshape(len(steps), len(tags))
    values[1, 0], values[2, -1] = np.nan, np.inf
    walls = 1.7e9 + np.arange(len(steps)) * 0.25
    if encode(steps, walls, values, tags) == encode_with_tensorboard(steps, walls, values, tags):
        return encode
    print("loggers: TensorBoard's event layout is not the one this version encodes: its own (slower) "
          "serialiser writes the events", file=sys.stderr)
    return encode_with_tensorboard


def file_version_record() -> bytes:
    event_cls, _ = proto()
    event = event_cls(wall_time=time.time(), file_version="brain.Event:2")  # what every events file opens with
    return frame(np.frombuffer(event.SerializeToString(), dtype=np.uint8)[None, :])


# --------------------------------------------------------------------------------------------------
# reading the records back: where the file is cut


def _read_varint(buf, pos: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = buf[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value, pos
        shift += 7


def event_step(buf, pos: int, end: int) -> int | None:
    """The step of the Event in buf[pos:end] (0 where proto3 leaves it out); None for a file_version event."""
    step = 0
    while pos < end:
        key, pos = _read_varint(buf, pos)
        field, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _read_varint(buf, pos)
            if field == 2:
                step = value
        elif wire == 1:
            pos += 8
        elif wire == 5:
            pos += 4
        elif wire == 2:
            size, pos = _read_varint(buf, pos)
            if field == 3:  # file_version
                return None
            pos += size
        else:
            raise ValueError(f"wire type {wire}")
    return step


def cut(path: Path, episodes: int) -> int:
    """Drop the events of steps >= episodes (written after the last checkpoint) and a torn last record (a write
    cut by a kill or a full disk), and anything after a step that does not rise; the number of episodes the file
    then holds, 0 .. episodes.

    Only a tail goes, by truncating the file (the bytes kept are never rewritten: an interrupted cut leaves what
    was there)."""
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        return 0
    with path.open("rb") as fh:
        buf = fh.read()
    pos = held = 0
    last = -1
    while pos + 12 <= size:
        (length,) = struct.unpack_from("<Q", buf, pos)
        end = pos + 12 + length + 4
        if end > size:
            break  # torn
        try:
            step = event_step(buf, pos + 12, pos + 12 + length)
        except (ValueError, IndexError):
            break
        if step is not None:
            if step >= episodes or step <= last:
                break
            last, held = step, held + 1
        pos = end
    if pos < size:
        os.truncate(path, pos)
    return held


# --------------------------------------------------------------------------------------------------
# the loggers of one learner


class NoLog:
    """No logger on: nothing written, nothing read."""

    def append(self, first: int, metrics: dict, seconds: float) -> None:
        """A chunk's rows: episodes first, first + 1, ..., trained in the `seconds` that have just ended."""

    def truncate(self, episodes: int) -> None:
        pass

    def sync(self) -> None:
        pass


NO_LOG = NoLog()


class TensorBoardLog(NoLog):
    """One learner's events file in a run directory (see the module's doc)."""

    def __init__(self, run_dir: Path, kind: str):
        self.path = events_path(run_dir, kind)
        self.tags = METRICS
        self.encode = encoder(self.tags)

    def append(self, first: int, metrics: dict, seconds: float) -> None:
        n = len(metrics[METRICS[0]])
        if n == 0:
            return
        ended = time.time()
        started = ended - seconds
        values = np.stack([np.asarray(metrics[c], dtype=np.float64) for c in self.tags], axis=1)
        walls = started + (ended - started) * np.arange(1, n + 1) / n  # the chunk's episodes, spread over its time
        steps = np.arange(first, first + n)
        # in blocks that stay in the cache (a table's chunk is 10^5 episodes and more): 4 times faster than at once
        data = b"".join(self.encode(steps[i:i + BLOCK], walls[i:i + BLOCK], values[i:i + BLOCK], self.tags)
                        for i in range(0, n, BLOCK))
        if not self.path.exists():
            self.path.parent.mkdir(parents=True, exist_ok=True)
            data = file_version_record() + data
        with self.path.open("ab") as fh:  # one write a chunk: a kill leaves at most a torn last record (`cut`)
            fh.write(data)

    def truncate(self, episodes: int) -> None:
        cut(self.path, episodes)

    def sync(self) -> None:
        """To disk before a checkpoint, as metrics.csv is: no checkpoint is ahead of its events."""
        if self.path.exists():
            fd = os.open(self.path, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)


def open_log(log, run_dir: Path, kind: str) -> NoLog:
    """Learner `kind`'s loggers in run_dir, as the config's LogConfig `log` asks (NO_LOG: none)."""
    if not log.tensorboard:
        return NO_LOG
    check(log)
    return TensorBoardLog(run_dir, kind)


def reconcile(log, run_dir: Path, checkpoints: dict[str, int]) -> list[str]:
    """On resume: each learner's events cut back to its checkpoint's episodes, as metrics.csv's rows are; notes of
    what the events then lack (a file deleted by hand: metrics.csv still has those episodes)."""
    if not log.tensorboard:
        return []
    check(log)
    notes = []
    for kind, episodes in checkpoints.items():
        held = cut(events_path(run_dir, kind), episodes)
        if held < episodes:
            notes.append(f"{DIR}/{kind}: the events end at episode {held:,}, the checkpoint at {episodes:,}: "
                         f"TensorBoard lacks episodes {held:,} .. {episodes - 1:,} (metrics.csv has them)")
    return notes
