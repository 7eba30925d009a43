"""Reads a run folder's TensorBoard event files with TensorBoard's own
reader and prints, as JSON, each scalar tag's number of points and its last
(step, value): the check that what the learner writes is what TensorBoard
and `wandb sync` read."""

import json
import sys

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator


def main(run_dir: str) -> None:
    acc = EventAccumulator(run_dir, size_guidance={"scalars": 0})
    acc.Reload()
    out = {}
    for tag in acc.Tags()["scalars"]:
        points = acc.Scalars(tag)
        out[tag] = {"points": len(points), "step": points[-1].step, "value": points[-1].value}
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1])
