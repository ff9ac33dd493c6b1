"""Opens a `taco export lerobot` directory with LeRobot's own reader and compares every frame
with what taco derived (interop/tests/lerobot.rs writes `expected.json` and one raw rgb file per
camera: the derived frames in dataset order).

    lerobot_read.py DATASET_DIR EXPECTED_DIR

Prints one JSON report; the Rust test judges it.
"""

import json
import sys
from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset


def main() -> None:
    root, expected_dir = Path(sys.argv[1]), Path(sys.argv[2])
    expected = json.loads((expected_dir / "expected.json").read_text())
    ds = LeRobotDataset("taco/export", root=root)
    report = {
        "num_episodes": ds.num_episodes,
        "num_frames": ds.num_frames,
        "episode_lengths": [int(x) for x in ds.meta.episodes["length"]],
        "fps": ds.fps,
        "camera_keys": list(ds.meta.camera_keys),
        "features": sorted(ds.features),
        "video_backend": ds.video_backend,
        "value_mismatches": {},
        "max_value_diff": {},
        "tasks": [],
        "indices_ok": True,
        "images": {},
    }
    frames = {
        cam: np.fromfile(expected_dir / f"{cam}.rgb", dtype=np.uint8).reshape(-1, h, w, 3)
        for cam, (w, h) in expected["cameras"].items()
    }
    diffs = {cam: [] for cam in frames}
    for i in range(len(ds)):
        item = ds[i]
        want = expected["frames"][i]
        if (
            int(item["index"]) != i
            or int(item["episode_index"]) != want["episode_index"]
            or int(item["frame_index"]) != want["frame_index"]
        ):
            report["indices_ok"] = False
        if want["frame_index"] == 0:
            report["tasks"].append(item["task"])
        for key in ("observation.state", "observation.environment_state", "action"):
            got = item[key].numpy()
            ref = np.asarray(want[key], dtype=np.float32)
            if got.dtype != np.float32 or got.shape != ref.shape or not np.array_equal(got, ref):
                report["value_mismatches"][key] = report["value_mismatches"].get(key, 0) + 1
            if got.shape == ref.shape:
                d = float(np.max(np.abs(got.astype(np.float64) - ref)))
                report["max_value_diff"][key] = max(report["max_value_diff"].get(key, 0.0), d)
        for cam, ref_frames in frames.items():
            # LeRobot hands frames over as float32 (C, H, W) in [0, 1].
            got = item[cam].numpy()
            got_u8 = np.rint(np.transpose(got, (1, 2, 0)) * 255.0).astype(np.int16)
            diffs[cam].append(np.abs(got_u8 - ref_frames[i].astype(np.int16)))
    for cam, ds_ in diffs.items():
        d = np.stack(ds_)
        mse = np.mean((d.astype(np.float64)) ** 2, axis=(1, 2, 3))
        psnr = np.where(mse > 0, 10 * np.log10(255.0**2 / np.maximum(mse, 1e-12)), np.inf)
        report["images"][cam] = {
            "frames": int(d.shape[0]),
            "max_abs_diff": int(d.max()),
            "mean_abs_diff": float(d.mean()),
            "min_psnr_db": float(psnr.min()) if np.isfinite(psnr.min()) else None,
        }
    report["chunks"] = check_chunks(root, expected, ds.fps, list(frames))
    report["delete_episodes"] = check_delete_episodes(ds, expected_dir / "deleted")
    print(json.dumps(report))


def check_delete_episodes(ds: LeRobotDataset, out: Path) -> dict:
    """LeRobot's own dataset tool on the export: deleting the first episode re-aggregates the
    per-episode statistics (it validates their types and shapes); the result must open, and its
    stats must be those of the frames that remain."""
    from lerobot.datasets.dataset_tools import delete_episodes

    kept = delete_episodes(ds, episode_indices=[0], output_dir=out, repo_id="taco/deleted")
    back = LeRobotDataset("taco/deleted", root=out)
    stats = back.meta.stats
    first_len = int(ds.meta.episodes[0]["length"])
    remaining = np.stack(
        [ds[i]["observation.state"].numpy().astype(np.float64) for i in range(first_len, len(ds))]
    )
    mean_err = float(np.max(np.abs(np.asarray(stats["observation.state"]["mean"]) - remaining.mean(0))))
    return {
        "num_episodes": back.num_episodes,
        "num_frames": back.num_frames,
        "stats_features": sorted(stats),
        "state_mean_error": mean_err,
        "state_count": int(np.asarray(stats["observation.state"]["count"]).reshape(-1)[0]),
        "image_mean_shape": list(np.asarray(stats[ds.meta.camera_keys[0]]["mean"]).shape),
        "kept_frames": kept.num_frames,
    }


def check_chunks(root: Path, expected: dict, fps: int, cameras: list) -> dict:
    """What a LeRobot policy's training reads: action chunks and past frames by
    `delta_timestamps` (ACT, Diffusion), which LeRobot resolves from each frame's timestamp
    within its tolerance and pads at episode ends."""
    horizon = 8
    delta = {"action": [k / fps for k in range(horizon)]}
    for cam in cameras:
        delta[cam] = [-1 / fps, 0.0]
    ds = LeRobotDataset("taco/export", root=root, delta_timestamps=delta)
    frames = expected["frames"]
    starts = [i for i, f in enumerate(frames) if f["frame_index"] == 0]
    picks = sorted({0, 1, starts[-1] - 3, starts[-1] - 1, starts[-1], len(frames) - 2})
    out = {"checked": 0, "mismatches": []}
    for i in picks:
        item = ds[i]
        episode = frames[i]["episode_index"]
        for k in range(horizon):
            j = i + k
            inside = j < len(frames) and frames[j]["episode_index"] == episode
            if bool(item["action_is_pad"][k]) == inside:
                out["mismatches"].append(f"frame {i}: action {k} pad flag")
            elif inside and not np.array_equal(
                item["action"][k].numpy(), np.asarray(frames[j]["action"], dtype=np.float32)
            ):
                out["mismatches"].append(f"frame {i}: action {k} is not frame {j}'s")
        for cam in cameras:
            if tuple(item[cam].shape[:2]) != (2, 3):
                out["mismatches"].append(f"frame {i}: {cam} has shape {tuple(item[cam].shape)}")
            first = frames[i]["frame_index"] == 0
            if bool(item[f"{cam}_is_pad"][0]) != first:
                out["mismatches"].append(f"frame {i}: {cam} past-frame pad flag")
        out["checked"] += 1
    return out


if __name__ == "__main__":
    main()
