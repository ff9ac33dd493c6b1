"""Reference VR bridge for taco, outside the Rust build: replays a JSON-lines recording of
controller samples onto taco/<robot>/vr/controller with plain eclipse-zenoh, as a SteamVR or
OpenXR bridge would publish live samples, and optionally prints the EeCommand targets that
come back on taco/<robot>/robot/cmd.

Recording format: one VrControllerState JSON object per line (the fields of
`taco schemas`' taco.VrControllerState.json): tracking_from_controller {pos_m, quat_xyzw} in
VR tracking space (metres, y up), tracking_valid, grip, menu, trigger (0..1), trackpad [x, y],
trackpad_pressed, and stamp_ns. Samples are re-stamped with this machine's clock and sent with
the recording's spacing (90 Hz for a typical headset); seq counts from 1.

    python replay_controller.py --connect tcp/127.0.0.1:7447 session.jsonl [--robot r1] [--print-commands]

Needs only `pip install eclipse-zenoh` (1.x).
"""

import argparse
import json
import sys
import threading
import time

import zenoh

ENC_VR = "application/json;taco.VrControllerState"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("recording", help="JSON lines, one VrControllerState per line")
    ap.add_argument("--connect", default="tcp/127.0.0.1:7447", help="Zenoh endpoint of a taco node or router")
    ap.add_argument("--namespace", default="taco")
    ap.add_argument("--robot", default="r1")
    ap.add_argument("--print-commands", action="store_true", help="print robot/cmd samples as JSON lines on stdout")
    args = ap.parse_args()

    samples = []
    with open(args.recording) as f:
        for n, line in enumerate(f, 1):
            line = line.strip()
            if not line:
                continue
            try:
                samples.append(json.loads(line))
            except json.JSONDecodeError as e:
                sys.exit(f"{args.recording}:{n}: not JSON: {e}")
    if not samples:
        sys.exit(f"{args.recording}: no samples")

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("peer"))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    prefix = f"{args.namespace}/{args.robot}"
    lock = threading.Lock()
    received = []

    def on_cmd(sample):
        try:
            cmd = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        with lock:
            received.append(cmd)

    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(f"{prefix}/robot/cmd", on_cmd) if args.print_commands else None
        pub = session.declare_publisher(f"{prefix}/vr/controller", encoding=zenoh.Encoding(ENC_VR))
        time.sleep(0.5)  # let the session connect before the first sample
        t0_wall = time.monotonic()
        t0_rec = samples[0].get("stamp_ns", 0)
        for seq, s in enumerate(samples, 1):
            due = (s.get("stamp_ns", t0_rec) - t0_rec) / 1e9
            delay = t0_wall + due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            s = dict(s)
            s["stamp_ns"] = time.time_ns()
            s["seq"] = seq
            pub.put(json.dumps(s))
        time.sleep(0.3)  # the last commands in flight
        if sub is not None:
            sub.undeclare()
    with lock:
        for cmd in received:
            print(json.dumps(cmd))
    print(f"replayed {len(samples)} samples, received {len(received)} commands", file=sys.stderr)


if __name__ == "__main__":
    main()
