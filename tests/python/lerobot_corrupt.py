"""Puts a NaN into one frame's `observation.state` of a LeRobot dataset's data files, with
pyarrow as any other writer would, for `taco import lerobot`'s bad-input test
(interop/tests/lerobot_import.rs).

    lerobot_corrupt.py DATASET_DIR EPISODE_INDEX FRAME_INDEX
"""

import json
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq


def main() -> None:
    root, episode, frame = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
    hit = 0
    for path in sorted(root.glob("data/*/*.parquet")):
        table = pq.read_table(path)
        rows = table.to_pydict()
        for i, (e, f) in enumerate(zip(rows["episode_index"], rows["frame_index"])):
            if e == episode and f == frame:
                rows["observation.state"][i][0] = float("nan")
                hit += 1
        if hit:
            pq.write_table(pa.Table.from_pydict(rows, schema=table.schema), path)
            break
    print(json.dumps({"corrupted": hit}))


if __name__ == "__main__":
    main()
