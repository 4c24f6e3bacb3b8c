#!/usr/bin/env python3
"""Read a training run's TensorBoard events with TensorBoard's own reader and check them
against the run's metrics.csv: every column a scalar tag, one value per row where the CSV
has a number, equal to it in float32, at the row's episode as the step.

    python3 scripts/check_tensorboard.py RUN_DIR

Exits non-zero with a message naming what is wrong. CI runs it on the demo's training run
(.ci/run).
"""

import csv
import math
import os
import sys

import numpy as np
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator


def fail(msg):
    sys.exit(f"check_tensorboard: {msg}")


def main():
    run = sys.argv[1]
    tb = os.path.join(run, "tensorboard")
    if not os.path.isdir(tb):
        fail(f"no {tb}")
    acc = EventAccumulator(tb, size_guidance={"scalars": 0})
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    with open(os.path.join(run, "metrics.csv"), newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        fail("metrics.csv has no rows")
    checked = 0
    for col in rows[0]:
        if col == "episode":
            continue
        want = [(int(r["episode"]), float(r[col])) for r in rows if math.isfinite(float(r[col]))]
        if not want:
            continue
        if col not in tags:
            fail(f"no scalar {col!r} (tags: {sorted(tags)})")
        got = [(e.step, e.value) for e in acc.Scalars(col)]
        if [s for s, _ in got] != [s for s, _ in want]:
            fail(f"{col}: steps {[s for s, _ in got][:8]}..., expected {[s for s, _ in want][:8]}...")
        for (s, g), (_, w) in zip(got, want):
            if g != np.float32(w):
                fail(f"{col} at step {s}: {g}, metrics.csv {w}")
        checked += len(got)
    print(f"check_tensorboard: {tb}: {len(tags)} tags, {checked} values equal to metrics.csv")


if __name__ == "__main__":
    main()
