"""Checks a run directory's TensorBoard event files against its CSV files.

    python check_tensorboard.py RUN_DIR

Reads RUN_DIR/tb/ twice: record by record (TFRecord framing with both masked
CRC-32C checks, the first event's file_version "brain.Event:2", the file
name) and through TensorBoard's own EventAccumulator (tensorboard 2.21.0,
scripts/requirements.txt), whose scalars must be exactly metrics.csv's: one
tag per column (SB3's names and namespaces, `tag()` below: the rule of
learner/src/engine/metrics.rs `tb_tag`, written again here as the oracle),
a point at step env_steps for every non-empty cell, the value the cell's
number as a float32; and eval.csv's return_mean and return_se as
eval/mean_reward and eval/mean_reward_se (metrics.csv's eval_return, the
same number, is not a tag). Exit 0 and "ok: ..." when all agree, 1 with the
first difference otherwise.
"""

import csv
import os
import re
import struct
import sys

import numpy as np
from tensorboard.backend.event_processing import event_accumulator
from tensorboard.compat.proto.event_pb2 import Event
from tensorboard.compat.tensorflow_stub.pywrap_tensorflow import masked_crc32c


def fail(msg):
    print(f"check_tensorboard: {msg}", file=sys.stderr)
    sys.exit(1)


def records(path):
    with open(path, "rb") as f:
        data = f.read()
    pos = 0
    while pos < len(data):
        header = data[pos : pos + 8]
        (length,) = struct.unpack("<Q", header)
        (crc,) = struct.unpack("<I", data[pos + 8 : pos + 12])
        if crc != masked_crc32c(header):
            fail(f"{path}: length CRC at byte {pos}")
        body = data[pos + 12 : pos + 12 + length]
        (crc,) = struct.unpack("<I", data[pos + 12 + length : pos + 16 + length])
        if len(body) != length or crc != masked_crc32c(body):
            fail(f"{path}: data CRC at byte {pos}")
        yield body
        pos += 16 + length


SB3 = {
    "iteration": "time/iterations",
    "env_steps": "time/total_timesteps",
    "wall_s": "time/time_elapsed",
    "sps": "time/fps",
    "train_return": "rollout/ep_rew_mean",
    "policy_loss": "train/policy_gradient_loss",
}
TIME = {"collect_s", "update_s", "eval_s", "checkpoint_s"}


def tag(col):
    if col == "eval_return":
        return None
    if col in SB3:
        return SB3[col]
    if col.startswith("kl_"):
        return "kl/" + col[3:]
    if col in ("ratings", "rounds") or col.startswith("reward_"):
        return "rating/" + col
    if col in TIME:
        return "time/" + col
    return "train/" + col


def expected(run):
    want = {}
    with open(os.path.join(run, "metrics.csv")) as f:
        rows = list(csv.DictReader(f))
    for row in rows:
        step = int(row["env_steps"])
        for col, cell in row.items():
            if cell != "" and tag(col) is not None:
                want.setdefault(tag(col), []).append((step, float(np.float32(float(cell)))))
    eval_path = os.path.join(run, "eval.csv")
    if os.path.exists(eval_path):
        with open(eval_path) as f:
            for row in csv.DictReader(f):
                step = int(row["env_steps"])
                for col, name in [("return_mean", "mean_reward"), ("return_se", "mean_reward_se")]:
                    v = float(row[col])
                    if np.isfinite(v):
                        want.setdefault(f"eval/{name}", []).append(
                            (step, float(np.float32(v)))
                        )
    return want, len(rows)


def main():
    run = sys.argv[1]
    tb = os.path.join(run, "tb")
    files = sorted(os.listdir(tb))
    if len(files) != 1:
        fail(f"expected one event file in {tb}, found {files}")
    name = files[0]
    if not re.fullmatch(r"events\.out\.tfevents\.\d{10}\.[^/]+", name):
        fail(f"file name {name}")
    events = [Event.FromString(r) for r in records(os.path.join(tb, name))]
    if not events or events[0].file_version != "brain.Event:2":
        fail(f"first event is not file_version brain.Event:2: {events[:1]}")

    acc = event_accumulator.EventAccumulator(tb, size_guidance={event_accumulator.SCALARS: 0})
    acc.Reload()
    got = {
        tag: [(s.step, s.value) for s in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]
    }
    want, n_rows = expected(run)
    if sorted(got) != sorted(want):
        fail(f"tags differ: in TensorBoard {sorted(got)}, in the CSV files {sorted(want)}")
    for tag in want:
        if got[tag] != want[tag]:
            fail(f"tag {tag}: TensorBoard {got[tag]} != CSV {want[tag]}")
    print(f"ok: {len(want)} tags, {n_rows} metrics rows, {len(events)} events")


main()
