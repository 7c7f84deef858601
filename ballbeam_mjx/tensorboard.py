"""TensorBoard event files of a training run, one scalar per metric and iteration: every
loss term, the PPO diagnostics (approximate KL, clip fraction, explained variance:
rpo.DIAGNOSTICS), the return, the failure rate, the curriculum's e_goal, and the
monitoring SR once per call. Tags are ``run<i>/<metric>``; run i is variant-major, seed-minor
(training.Runs).

Use as a progress callback: ``training.train(..., progress_fn=TensorBoard(logdir, cfg))``
and open it with ``tensorboard --logdir <logdir>``.

Each call's events are one file of their own (``events.out.tfevents.<call>.ballbeam``),
written atomically (results.atomic_write_bytes), in TensorBoard's format (TFRecords of
tensorboardX's Event protobufs). Why not tensorboardX's SummaryWriter: it appends to one
file per process, which a killed process can leave ending in half a record, and a resumed
run would append the calls between its checkpoint and the kill a second time. A file per
call is complete or absent, and a resumed run rewrites the calls it repeats, so a killed
and resumed run's event files hold exactly the uninterrupted run's scalars.
"""

from __future__ import annotations

import struct
import time
from pathlib import Path

import numpy as np
from tensorboardX.proto import event_pb2, summary_pb2
from tensorboardX.record_writer import masked_crc32c

from .results import atomic_write_bytes


def _record(data: bytes) -> bytes:
    """One TFRecord: length (8 bytes), its masked CRC-32C (4), the data, its CRC (4)."""
    header = struct.pack("<Q", len(data))
    return (header + struct.pack("<I", masked_crc32c(header)) + data
            + struct.pack("<I", masked_crc32c(data)))


def _event(step: int, values: list, wall_time: float) -> bytes:
    summary = summary_pb2.Summary(value=[summary_pb2.Summary.Value(tag=t, simple_value=v)
                                         for t, v in values])
    return _record(event_pb2.Event(wall_time=wall_time, step=step,
                                   summary=summary).SerializeToString())


class TensorBoard:
    """A ``progress_fn`` that writes each call's per-iteration metrics as one event file."""

    def __init__(self, logdir: Path, iterations_per_call: int):
        self.logdir = Path(logdir)
        self.per_call = iterations_per_call

    def __call__(self, call: int, metrics: dict, sr, history: dict) -> None:
        now = time.time()
        values = {k: np.asarray(v) for k, v in metrics.items()}  # [runs, iterations]
        first = (call - 1) * self.per_call
        iterations = next(iter(values.values())).shape[1]
        parts = [_record(event_pb2.Event(wall_time=now, file_version="brain.Event:2")
                         .SerializeToString())]
        for i in range(iterations):
            parts.append(_event(first + i + 1, [(f"run{run}/{name}", float(v[run, i]))
                                                for name, v in values.items()
                                                for run in range(v.shape[0])], now))
        parts.append(_event(call * self.per_call, [(f"run{run}/monitor_sr", float(x))
                                                   for run, x in enumerate(sr)], now))
        atomic_write_bytes(self.logdir / f"events.out.tfevents.{call:06d}.ballbeam",
                           b"".join(parts))


def read_scalars(logdir: Path) -> dict[str, list[tuple[int, float]]]:
    """{tag: [(step, value), ...]} from the event files under ``logdir``, read with
    tensorboardX's own protobufs (for tests and notebooks; TensorBoard is not needed). A
    truncated or corrupt record is a ValueError naming the file."""
    out: dict = {}
    for f in sorted(Path(logdir).rglob("events.out.tfevents.*")):
        data, pos = f.read_bytes(), 0
        while pos < len(data):
            if pos + 12 > len(data):
                raise ValueError(f"{f}: truncated record at byte {pos}")
            header, (crc,) = data[pos:pos + 8], struct.unpack("<I", data[pos + 8:pos + 12])
            (n,) = struct.unpack("<Q", header)
            body = data[pos + 12:pos + 12 + n]
            tail = data[pos + 12 + n:pos + 16 + n]
            if crc != masked_crc32c(header) or len(body) < n or len(tail) < 4 \
                    or struct.unpack("<I", tail)[0] != masked_crc32c(body):
                raise ValueError(f"{f}: truncated or corrupt record at byte {pos}")
            event = event_pb2.Event.FromString(body)
            pos += 16 + n
            for v in event.summary.value:
                out.setdefault(v.tag, []).append((event.step, v.simple_value))
    return out
