"""A VR bridge written without any taco code: plain eclipse-zenoh and json.

It is what a SteamVR or OpenXR bridge does: put VrControllerState JSON on
taco/<robot>/vr/controller. To prove the other direction too, it waits for a RobotState from
the Rust side and prints it. Used by tests/tests/python_interop.rs.

    python bridge_interop.py tcp/127.0.0.1:PORT
"""

import json
import sys
import threading
import time

import zenoh

ENC_VR = "application/json;taco.VrControllerState"
ENC_STATE = "application/json;taco.RobotState"


def controller_sample(seq):
    return {
        "stamp_ns": time.time_ns(),
        "seq": seq,
        "tracking_from_controller": {"pos_m": [0.1, 1.1 + 0.001 * seq, -0.2], "quat_xyzw": [0.0, 0.0, 0.0, 1.0]},
        "tracking_valid": True,
        "grip": seq % 2 == 0,
        "menu": False,
        "trigger": 0.5,
        "trackpad": [0.0, 0.0],
        "trackpad_pressed": False,
    }


def main():
    endpoint = sys.argv[1]
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("peer"))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    got = threading.Event()
    received = {}

    def on_state(sample):
        if str(sample.encoding) != ENC_STATE:
            return
        received.update(json.loads(sample.payload.to_bytes()))
        got.set()

    with zenoh.open(conf) as session:
        session.declare_subscriber("taco/r1/robot/state", on_state)
        # First a sample a broken bridge might send: NaN is not JSON, taco must skip it.
        bad = controller_sample(0)
        bad["trigger"] = float("nan")
        session.put("taco/r1/vr/controller", json.dumps(bad).encode(), encoding=zenoh.Encoding(ENC_VR))
        seq = 1
        deadline = time.monotonic() + 20.0
        while not got.is_set() and time.monotonic() < deadline:
            session.put(
                "taco/r1/vr/controller",
                json.dumps(controller_sample(seq)).encode(),
                encoding=zenoh.Encoding(ENC_VR),
            )
            seq += 1
            got.wait(0.02)
    if not got.is_set():
        print("no RobotState received", file=sys.stderr)
        return 1
    print(json.dumps(received))
    return 0


if __name__ == "__main__":
    sys.exit(main())
