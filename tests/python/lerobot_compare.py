"""Opens two LeRobot datasets with LeRobot's own reader and reports how far apart they are,
frame by frame: for `taco export` → `taco import` → `taco export` (interop/tests/lerobot.rs).
Angles are compared modulo 2π.

    lerobot_compare.py FIRST_DIR SECOND_DIR

Prints one JSON report; the Rust test judges it.
"""

import json
import sys

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset


def angle_dims(ds: LeRobotDataset, key: str) -> np.ndarray:
    """Which values of a feature are angles (`*_rad`, `*/roll|pitch|yaw`): taco keeps poses as
    quaternions, so an euler angle that float32 rounding put past ±π comes back wrapped."""
    names = ds.features[key].get("names")
    if isinstance(names, dict) and len(names) == 1:
        names = next(iter(names.values()))
    if not isinstance(names, list):
        return np.zeros(0, dtype=bool)
    ends = ("_rad", "/roll", "/pitch", "/yaw")
    return np.array([isinstance(n, str) and n.endswith(ends) for n in names])


def main() -> None:
    a = LeRobotDataset("taco/first", root=sys.argv[1])
    b = LeRobotDataset("taco/second", root=sys.argv[2])
    report = {
        "num_episodes": [a.num_episodes, b.num_episodes],
        "num_frames": [a.num_frames, b.num_frames],
        "fps": [a.fps, b.fps],
        "features": [sorted(a.features), sorted(b.features)],
        "max_diff": {},
        "indices_equal": True,
        "tasks_equal": True,
    }
    if a.num_frames == b.num_frames:
        for i in range(len(a)):
            x, y = a[i], b[i]
            for key in ("index", "episode_index", "frame_index"):
                if int(x[key]) != int(y[key]):
                    report["indices_equal"] = False
            if x["task"] != y["task"]:
                report["tasks_equal"] = False
            for key in x:
                if key in ("task", "index", "episode_index", "frame_index", "task_index"):
                    continue
                u = x[key].numpy().astype(np.float64)
                v = y[key].numpy().astype(np.float64) if key in y else None
                if v is None or u.shape != v.shape:
                    d = float("inf")
                else:
                    diff = np.abs(u - v)
                    angles = angle_dims(a, key)
                    if angles.shape == diff.shape:
                        wrapped = np.abs(np.mod(u - v + np.pi, 2 * np.pi) - np.pi)
                        diff = np.where(angles, wrapped, diff)
                    d = float(np.max(diff))
                report["max_diff"][key] = max(report["max_diff"].get(key, 0.0), d)
    print(json.dumps(report))


if __name__ == "__main__":
    main()
