"""Reads a run's TensorBoard folder with TensorBoard's own readers and prints what they
hold as JSON: {"files": N, "scalars": {tag: [[step, float32 bits], ...]}, "tensors": ...}.

"scalars" is the classic EventAccumulator's view; "tensors" is the plugin
EventAccumulator's (what `tensorboard --load_fast=false` serves), which handles restarts
(SessionLog START) differently. Used by tests/run_metrics.rs to check that the event
files iob writes say exactly what its CSVs say; float32 bits make the comparison exact.
"""

import json
import os
import struct
import sys

from tensorboard.backend.event_processing import event_accumulator
from tensorboard.backend.event_processing import plugin_event_accumulator
from tensorboard.util import tensor_util


def bits(value: float) -> int:
    return struct.unpack("<I", struct.pack("<f", value))[0]


def main() -> None:
    if len(sys.argv) != 2:
        sys.exit("usage: read_scalars.py <run>/tensorboard")
    folder = sys.argv[1]
    files = [f for f in os.listdir(folder) if "tfevents" in f]
    # Size guidance 0 keeps every point (the defaults sample).
    classic = event_accumulator.EventAccumulator(
        folder, size_guidance={event_accumulator.SCALARS: 0}
    )
    classic.Reload()
    scalars = {
        tag: [[e.step, bits(e.value)] for e in classic.Scalars(tag)]
        for tag in classic.Tags()["scalars"]
    }
    plugin = plugin_event_accumulator.EventAccumulator(
        folder, size_guidance={plugin_event_accumulator.TENSORS: 0}
    )
    plugin.Reload()
    tensors = {
        tag: [
            [e.step, bits(tensor_util.make_ndarray(e.tensor_proto).item())]
            for e in plugin.Tensors(tag)
        ]
        for tag in plugin.Tags()["tensors"]
    }
    print(json.dumps({"files": len(files), "scalars": scalars, "tensors": tensors}))


if __name__ == "__main__":
    main()
