"""A policy client written without any taco code: plain eclipse-zenoh, cbor2 and json.
It asks a taco policy server for its handshake, builds observations of the announced sizes
(zero images, a neutral robot_obs), sends a goal and 20 steps of one session, checks every
reply (echoed stamp and seq, 7 finite actions, gripper ±1, server timing), measures the
round trip on its own clock, then sends a malformed payload and a wrong-size image, which must
come back as typed error replies. Prints a JSON report. Used by tests/tests/policy_python.rs.

    python policy_client.py tcp/127.0.0.1:PORT POLICY
"""

import json
import math
import sys
import time

import cbor2
import zenoh

ENC_REQ = "application/cbor;taco.ActRequest"
ENC_REPLY = "application/cbor;taco.ActReply"
ENC_INFO = "application/json;taco.PolicyInfo"
ENC_ERR = "application/json;taco.ErrorReply"


def get_one(session, selector, payload=None, encoding=None, timeout=10.0):
    kwargs = {"timeout": timeout}
    if payload is not None:
        kwargs["payload"] = payload
        kwargs["encoding"] = zenoh.Encoding(encoding)
    replies = list(session.get(selector, **kwargs))
    if not replies:
        raise RuntimeError(f"no reply to {selector}")
    r = replies[0]
    if r.ok is not None:
        return True, str(r.ok.encoding), r.ok.payload.to_bytes()
    return False, str(r.err.encoding), r.err.payload.to_bytes()


def observation(info, robot_obs, shade):
    images = []
    for cam in info["cameras"]:
        bpp = 2 if cam["encoding"] == "16UC1" else 3
        images.append({
            "camera": cam["camera"],
            "encoding": cam["encoding"],
            "width": cam["width"],
            "height": cam["height"],
            "data": bytes([shade]) * (cam["width"] * cam["height"] * bpp),
        })
    return {
        "robot_obs": robot_obs,
        "scene_obs": [0.0] * info.get("scene_obs_dim", 0),
        "images": images,
    }


def main():
    endpoint, policy = sys.argv[1], sys.argv[2]
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("peer"))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    base = f"taco/policies/{policy}"
    report = {"steps": 0, "plan_ids": [], "latencies_ms": []}
    with zenoh.open(conf) as session:
        deadline = time.monotonic() + 20
        while True:
            try:
                ok, enc, body = get_one(session, f"{base}/info", timeout=2.0)
                break
            except RuntimeError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        assert ok and enc == ENC_INFO, (ok, enc, body)
        info = json.loads(body)
        report["info"] = info
        robot_obs = [0.5, 0.0, 0.3, 3.14, 0.0, 0.0, 0.04, 0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8, -1.0]
        robot_obs = robot_obs[: info["robot_obs_dim"]] + [0.0] * max(0, info["robot_obs_dim"] - 15)
        goal = observation(info, robot_obs, 200)
        for step in range(20):
            stamp = time.time_ns()
            req = {
                "session_id": "python-client",
                "stamp_ns": stamp,
                "seq": step,
                "observation": observation(info, robot_obs, 100),
                "goal": goal if step == 0 else None,
            }
            t0 = time.perf_counter()
            ok, enc, body = get_one(session, f"{base}/act", cbor2.dumps(req), ENC_REQ)
            report["latencies_ms"].append((time.perf_counter() - t0) * 1e3)
            assert ok, (enc, body)
            assert enc == ENC_REPLY, enc
            rep = cbor2.loads(body)
            assert rep["request_stamp_ns"] == stamp and rep["request_seq"] == step, rep
            assert rep["session_id"] == "python-client"
            a = rep["action"]
            assert len(a) == 7 and all(math.isfinite(v) and -1.0 <= v <= 1.0 for v in a), a
            assert a[6] in (-1.0, 1.0), a
            t = rep["timing"]
            assert t["inference_ns"] > 0 and t["preprocess_ns"] > 0, t
            report["plan_ids"].append(rep["plan_id"])
            report["checkpoint_id"] = rep["checkpoint_id"]
            report["steps"] += 1

        ok, enc, body = get_one(session, f"{base}/act", b"\xff\x00not cbor", ENC_REQ)
        assert not ok and enc == ENC_ERR, (ok, enc)
        report["malformed"] = json.loads(body)

        if info["cameras"]:
            # Frames of any size are resized as the training data was; a camera the model
            # reads but the observation lacks is the wrong shape.
            bad = observation(info, robot_obs, 10)
            bad["images"][0]["camera"] = "no_such_camera"
        else:
            bad = observation(info, robot_obs[:-1], 10)
        req = {"session_id": "python-client", "stamp_ns": 1, "seq": 99, "observation": bad, "goal": None}
        ok, enc, body = get_one(session, f"{base}/act", cbor2.dumps(req), ENC_REQ)
        assert not ok and enc == ENC_ERR, (ok, enc)
        report["wrong_shape"] = json.loads(body)
    print(json.dumps(report))


if __name__ == "__main__":
    main()
