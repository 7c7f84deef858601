"""TensorBoard event files of a training run (tensorboardX), one scalar per metric and
iteration: every loss term, the return, the failure rate, the curriculum's e_goal, and the
monitoring SR once per call. Tags are ``run<i>/<metric>``; run i is variant-major,
seed-minor (training.Runs).

Use as a progress callback: ``training.train(..., progress_fn=TensorBoard(logdir, cfg))``
and open it with ``tensorboard --logdir <logdir>``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


class TensorBoard:
    """A ``progress_fn`` that writes each call's per-iteration metrics."""

    def __init__(self, logdir: Path, iterations_per_call: int):
        self.logdir = Path(logdir)
        self.per_call = iterations_per_call
        self.writer = None  # opened at the first call: a run refused at start writes nothing

    def __call__(self, call: int, metrics: dict, sr, history: dict) -> None:
        if self.writer is None:
            from tensorboardX import SummaryWriter
            self.writer = SummaryWriter(str(self.logdir), flush_secs=10)
        values = {k: np.asarray(v) for k, v in metrics.items()}  # [runs, iterations]
        first = (call - 1) * self.per_call
        for name, v in values.items():
            for run in range(v.shape[0]):
                for i in range(v.shape[1]):
                    self.writer.add_scalar(f"run{run}/{name}", float(v[run, i]), first + i + 1)
        for run, x in enumerate(sr):
            self.writer.add_scalar(f"run{run}/monitor_sr", float(x), call * self.per_call)
        self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def read_scalars(logdir: Path) -> dict[str, list[tuple[int, float]]]:
    """{tag: [(step, value), ...]} from the event files under ``logdir``, read with
    tensorboardX's own protobufs (for tests and notebooks; TensorBoard is not needed).
    An event file is TFRecords: length (8 bytes), its CRC (4), the record, its CRC (4)."""
    import struct
    from tensorboardX.proto import event_pb2
    out: dict = {}
    for f in sorted(Path(logdir).rglob("events.out.tfevents.*")):
        data, pos = f.read_bytes(), 0
        while pos + 12 <= len(data):
            (n,) = struct.unpack("<Q", data[pos:pos + 8])
            event = event_pb2.Event.FromString(data[pos + 12:pos + 12 + n])
            pos += 12 + n + 4
            for v in event.summary.value:
                out.setdefault(v.tag, []).append((event.step, v.simple_value))
    return out
