"""Checks a recorded and derived taco dataset with no taco code: the Python `mcap` package
(mcap-protobuf-support for the Foxglove images) reads every raw and derived episode, and the
relative actions are recomputed here with numpy from the raw commands and compared with the
derived ones. Prints a JSON report on stdout. Used by tests/tests/record_derive_python.rs.

usage: check_derived.py DATASET_DIR RATE_HZ
"""

import glob
import json
import math
import os
import sys

import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

POS_SCALE_30HZ_M = 0.02
ROT_SCALE_30HZ_RAD = 0.05


def rotation(q):
    x, y, z, w = q
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def euler_xyz(r):
    """(roll, pitch, yaw) with R = Rz(yaw) Ry(pitch) Rx(roll) (CALVIN's "euler xyz")."""
    pitch = -math.asin(max(-1.0, min(1.0, r[2, 0])))
    if abs(r[2, 0]) > 1 - 1e-12:
        return [0.0, pitch, math.atan2(-r[0, 1], r[1, 1])]
    return [math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])]


def relative(prev, cur, rate_hz):
    pos_scale = POS_SCALE_30HZ_M * 30.0 / rate_hz
    rot_scale = ROT_SCALE_30HZ_RAD * 30.0 / rate_hz
    r_prev, r_cur = rotation(prev["q"]), rotation(cur["q"])
    dp = np.array(cur["p"]) - np.array(prev["p"])
    world = list(dp / pos_scale) + [v / rot_scale for v in euler_xyz(r_cur @ r_prev.T)]
    tcp = list((r_prev.T @ dp) / pos_scale) + [v / rot_scale for v in euler_xyz(r_prev.T @ r_cur)]
    clip = lambda v: [max(-1.0, min(1.0, x)) for x in v] + [cur["g"]]
    return clip(world), clip(tcp)


def read_raw(path):
    out = {"counts": {}, "images": {}, "cmds": [], "states": {}}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        for cid, ch in summary.channels.items():
            out["counts"][ch.topic] = summary.statistics.channel_message_counts.get(cid, 0)
        out["metadata"] = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        for _, ch, msg, img in reader.iter_decoded_messages(
            topics=[t for t in out["counts"] if "/camera/" in t and t.endswith(("/rgb", "/depth"))]
        ):
            info = out["images"].setdefault(ch.topic, {"decoded": 0, "sizes": set()})
            info["decoded"] += 1
            info["sizes"].add((img.width, img.height, img.encoding, len(img.data)))
        for _, ch, msg in reader.iter_messages(topics=["taco/r1/robot/cmd", "taco/r1/robot/state"]):
            m = json.loads(msg.data)
            pose = {"p": m["base_from_tcp"]["pos_m"], "q": m["base_from_tcp"]["quat_xyzw"],
                    "g": float(m["gripper_action"])}
            if ch.topic.endswith("/cmd"):
                out["cmds"].append((m["stamp_ns"], pose))
            else:
                out["states"][m["stamp_ns"]] = pose
    out["cmds"].sort(key=lambda c: c[0])
    return out


def read_derived(path):
    steps, frames = [], {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, ch, msg in reader.iter_messages(topics=["step"]):
            steps.append(json.loads(msg.data))
        cameras = [c.topic for c in reader.get_summary().channels.values() if c.topic.startswith("camera/")]
        for _, ch, msg, decoded in reader.iter_decoded_messages(topics=cameras):
            info = frames.setdefault(ch.topic, {"count": 0, "sizes": set()})
            info["count"] += 1
            info["sizes"].add((decoded.width, decoded.height, decoded.encoding))
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    steps.sort(key=lambda s: s["seq"])
    return steps, frames, metadata


def last_before(cmds, t):
    best = None
    for stamp, pose in cmds:
        if stamp < t:
            best = pose
        else:
            break
    return best


def main(dataset_dir, rate_hz):
    report = {"episodes": {}}
    for raw_path in sorted(glob.glob(os.path.join(dataset_dir, "raw", "*.mcap"))):
        eid = os.path.basename(raw_path)[: -len(".mcap")]
        raw = read_raw(raw_path)
        ep = {
            "counts": raw["counts"],
            "metadata": sorted(raw["metadata"]),
            "images": {t: {"decoded": i["decoded"], "sizes": sorted(i["sizes"])} for t, i in raw["images"].items()},
            "commands": len(raw["cmds"]),
        }
        derived_path = os.path.join(dataset_dir, "derived", f"{rate_hz}hz", f"{eid}.mcap")
        steps, frames, metadata = read_derived(derived_path)
        ep["steps"] = len(steps)
        ep["frames"] = {t: {"count": i["count"], "sizes": sorted(i["sizes"])} for t, i in frames.items()}
        ep["derived_metadata"] = metadata.get("derived", {})
        max_err, actions_err, moved = 0.0, 0.0, 0
        prev = None
        for k, s in enumerate(steps):
            t = s["stamp_ns"]
            t_next = steps[0]["stamp_ns"] + (k + 1) * 10**9 // rate_hz
            state = raw["states"][s["robot_state_stamp_ns"]]
            target = last_before(raw["cmds"], t_next) or state
            if prev is None:
                prev = last_before(raw["cmds"], t) or state
            world, tcp = relative(prev, target, rate_hz)
            max_err = max(max_err, max(abs(a - b) for a, b in zip(world, s["rel_actions_world"])),
                          max(abs(a - b) for a, b in zip(tcp, s["rel_actions_gripper"])))
            actions_err = max(actions_err, max(abs(a - b) for a, b in zip(target["p"], s["actions"][:3])))
            if max(abs(v) for v in world[:3]) > 0.01:
                moved += 1
            prev = target
        ep["max_rel_action_error"] = max_err
        ep["max_action_position_error_m"] = actions_err
        ep["steps_moving"] = moved
        report["episodes"][eid] = ep
    stats_path = os.path.join(dataset_dir, "derived", f"{rate_hz}hz", "stats.json")
    with open(stats_path) as f:
        stats = json.load(f)
    report["stats_steps"] = stats["steps"]
    report["stats_fields"] = sorted(stats["fields"])
    json.dump(report, sys.stdout)


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]))
