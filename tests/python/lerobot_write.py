"""Writes a small LeRobotDataset v3 with LeRobot's own writer (`LeRobotDataset.create`,
`add_frame`, `save_episode`, `finalize`: pyarrow parquet, its own video encoding, episodes
concatenated into one video file), for `taco import lerobot`'s test (interop/tests/lerobot.rs),
then reads it back with `LeRobotDataset` and writes what LeRobot decodes: `expected.json`
(values, tasks, lengths) and `<camera key>.rgb` (every frame as LeRobot hands it over, rgb8).

    lerobot_write.py DATASET_DIR EXPECTED_DIR

The state uses taco's robot_obs names (TCP pose, gripper width, 7 joints, gripper action) and
the action taco's absolute-target names, so that the import maps both.
"""

import json
import sys
from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

STATE_NAMES = [
    "tcp_x_m", "tcp_y_m", "tcp_z_m", "tcp_roll_rad", "tcp_pitch_rad", "tcp_yaw_rad",
    "gripper_width_m", "joint_1_rad", "joint_2_rad", "joint_3_rad", "joint_4_rad",
    "joint_5_rad", "joint_6_rad", "joint_7_rad", "gripper_action",
]
ACTION_NAMES = ["x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_rad", "gripper"]
FPS = 10
LENGTHS = [23, 31]
TASKS = ["push the red block left", "open the drawer"]
H, W = 48, 64


def frame(episode: int, i: int) -> dict:
    t = i / FPS
    x = 0.45 + 0.05 * np.sin(t + episode)
    y = -0.1 + 0.02 * t
    z = 0.3 + 0.01 * np.cos(2 * t)
    roll, pitch, yaw = np.pi - 0.05 * t, 0.1 * np.sin(t), 0.3 + 0.02 * i
    grip = 1.0 if i > LENGTHS[episode] // 2 else -1.0
    width = 0.04 if grip < 0 else 0.01
    joints = [0.1 * k + 0.01 * i for k in range(7)]
    state = np.array([x, y, z, roll, pitch, yaw, width, *joints, grip], dtype=np.float32)
    action = np.array([x + 0.01, y, z - 0.005, roll, pitch, yaw + 0.01, grip], dtype=np.float32)
    # A moving gradient with a square: structure that a lossy codec keeps recognisable.
    yy, xx = np.mgrid[0:H, 0:W]
    img = np.stack(
        [(xx * 4 + i * 3) % 256, (yy * 5 + episode * 60) % 256, ((xx + yy) * 2) % 256], axis=-1
    ).astype(np.uint8)
    sx = (5 + 2 * i) % (W - 12)
    img[10:22, sx : sx + 12] = [250, 30, 30]
    return {
        "observation.state": state,
        "action": action,
        "observation.images.front": img,
        "task": TASKS[episode],
    }


def main() -> None:
    root, expected_dir = Path(sys.argv[1]), Path(sys.argv[2])
    features = {
        "observation.state": {"dtype": "float32", "shape": (15,), "names": STATE_NAMES},
        "action": {"dtype": "float32", "shape": (7,), "names": ACTION_NAMES},
        "observation.images.front": {
            "dtype": "video",
            "shape": (H, W, 3),
            "names": ["height", "width", "channels"],
        },
    }
    ds = LeRobotDataset.create(
        "taco/written-by-lerobot", fps=FPS, features=features, root=root, robot_type="panda"
    )
    for e, n in enumerate(LENGTHS):
        for i in range(n):
            ds.add_frame(frame(e, i))
        ds.save_episode()
    ds.finalize()

    back = LeRobotDataset("taco/written-by-lerobot", root=root)
    frames, pixels = [], []
    for i in range(len(back)):
        item = back[i]
        frames.append(
            {
                "episode_index": int(item["episode_index"]),
                "frame_index": int(item["frame_index"]),
                "timestamp": float(item["timestamp"]),
                "observation.state": item["observation.state"].numpy().astype(float).tolist(),
                "action": item["action"].numpy().astype(float).tolist(),
                "task": item["task"],
            }
        )
        chw = item["observation.images.front"].numpy()
        pixels.append(np.rint(np.transpose(chw, (1, 2, 0)) * 255.0).astype(np.uint8))
    np.stack(pixels).tofile(expected_dir / "observation.images.front.rgb")
    video_files = sorted(str(p.relative_to(root)) for p in root.glob("videos/**/*.mp4"))
    (expected_dir / "expected.json").write_text(
        json.dumps(
            {
                "frames": frames,
                "lengths": LENGTHS,
                "tasks": TASKS,
                "size": [W, H],
                "video_files": video_files,
                "codec": back.meta.info["features"]["observation.images.front"]["info"].get(
                    "video.codec"
                ),
            }
        )
    )
    print(json.dumps({"episodes": back.num_episodes, "frames": back.num_frames, "videos": video_files}))


if __name__ == "__main__":
    main()
