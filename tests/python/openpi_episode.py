"""The robot side of an episode, written against openpi's released client only
(`openpi_client.websocket_client_policy.WebsocketClientPolicy`, numpy): the Rust test runs the
simulator and hands this script each step's observation on stdin (one JSON line); the script
builds the observation dict an openpi robot runtime would, calls `infer`, and writes the action
back (one JSON line). At the end (an `{"end": true}` line) it checks that refused messages come
back as errors and that the server goes on, and prints a report as its last line.

    python openpi_episode.py ws://127.0.0.1:PORT API_KEY
"""

import base64
import json
import sys
import time

import numpy as np
from openpi_client.websocket_client_policy import WebsocketClientPolicy

DTYPES = {"rgb8": np.uint8, "16UC1": np.dtype("<u2")}


def arrays(prefix, obs, out):
    out[f"{prefix}/state"] = np.asarray(obs["robot_obs"], dtype=np.float32)
    if obs.get("scene_obs"):
        out[f"{prefix}/scene_obs"] = np.asarray(obs["scene_obs"], dtype=np.float32)
    for img in obs["images"]:
        data = np.frombuffer(base64.b64decode(img["data"]), dtype=DTYPES[img["encoding"]])
        shape = (img["height"], img["width"], 3) if img["encoding"] == "rgb8" else (img["height"], img["width"])
        out[f"{prefix}/images/{img['camera']}"] = data.reshape(shape)


def main(uri, api_key):
    policy = WebsocketClientPolicy(uri, api_key=api_key)
    meta = policy.get_server_metadata()
    report = {"metadata": meta, "steps": 0, "round_trip_ms": []}
    last = None
    for line in sys.stdin:
        step = json.loads(line)
        if step.get("end"):
            break
        obs = {"session_id": step["session_id"], "prompt": "reach the goal"}
        arrays("observation", step["observation"], obs)
        if step.get("goal"):
            arrays("goal", step["goal"], obs)
        t0 = time.perf_counter()
        out = policy.infer(obs)
        report["round_trip_ms"].append((time.perf_counter() - t0) * 1e3)
        actions = out["actions"]
        assert isinstance(actions, np.ndarray) and actions.dtype == np.float32, type(actions)
        assert actions.shape == (1, 7), actions.shape
        print(json.dumps({
            "actions": [float(a) for a in actions[0]],
            "plan_id": int(out["plan_id"]),
            "infer_ms": float(out["server_timing"]["infer_ms"]),
        }), flush=True)
        report["steps"] += 1
        last = obs

    # Refusals: bytes that are not msgpack, a dict without a state, an image of the wrong
    # type (float, not uint8; a wrong size is fine: the server resizes as training did). Each must come back as an error (openpi's client raises on a text reply), and the
    # server must then answer a good observation again.
    errors = {}
    policy._ws.send(b"\xc1 not msgpack")
    errors["not_msgpack"] = policy._ws.recv()
    for name, bad in [
        ("no_state", {"prompt": "x"}),
        ("wrong_image", {**last, "observation/images/static": np.zeros((3, 5, 3), np.float32)}),
    ]:
        try:
            policy.infer(bad)
            errors[name] = None
        except RuntimeError as e:
            errors[name] = str(e)
    again = policy.infer(last)
    report["errors"] = errors
    report["after_errors"] = [float(a) for a in again["actions"][0]]
    print(json.dumps(report, default=str), flush=True)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2] if len(sys.argv) > 2 else None)
