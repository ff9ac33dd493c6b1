"""Synthesises a RealSense recording without a camera: a pyrealsense2 software device with a
depth and a colour sensor of known intrinsics and depth unit, N frames injected at --fps with
known pixel values, recorded to a .bag by rs.recorder. taco_realsense.py --playback reads it
through the same pipeline as a live camera (tests/tests/realsense_bridge.rs).

Pixel values (x = column, y = row, i = frame index from 0):
    depth raw (z16)  = 0 at x == 0 (no depth), else 1000 + 37*x + 11*y + 3*i
    colour (rgb8)    = (x % 256, y % 256, i % 256)
Depth and colour share one intrinsics and identity extrinsics, so aligning depth to colour
leaves every pixel where it was and the aligned depth in millimetres is raw * unit * 1000.
Frame i is stamped t0 + i * 1000/fps ms in the global time domain (t0 = the host clock at
start, ms), frame number i + 1, and injected at that pace in real time: playback replays a
recording at the pace it was written, not at the frames' stamps.

    python make_test_bag.py OUT.bag [--frames 45] [--width 640 --height 480 --fps 30]
                            [--depth-unit 0.0001] [--serial 000000000001]

Prints a JSON description of what it wrote (intrinsics, depth unit, stamps, and injected_s: the
time from the first frame to the last, the pace playback reproduces) on stdout.
"""

import argparse
import json
import os
import sys
import time

import numpy as np
import pyrealsense2 as rs

# Intrinsics as fractions of the image size (fx != fy, principal point off centre). Brown-Conrady
# with zero coefficients, as a D400's depth stream reports: with distortion, rs.align's round
# trip (undistort by iteration, distort again) moves a few percent of the pixels by one, and
# the aligned depth would no longer be the injected one pixel for pixel.
FX, FY, PPX, PPY = 0.95, 0.96, 0.503, 0.497
COEFFS = [0.0, 0.0, 0.0, 0.0, 0.0]


def depth_raw(width, height, i):
    x = np.arange(width, dtype=np.uint32)[None, :]
    y = np.arange(height, dtype=np.uint32)[:, None]
    d = 1000 + 37 * x + 11 * y + 3 * i
    d[:, 0] = 0
    return d.astype(np.uint16)


def colour(width, height, i):
    img = np.empty((height, width, 3), dtype=np.uint8)
    img[:, :, 0] = (np.arange(width) % 256)[None, :]
    img[:, :, 1] = (np.arange(height) % 256)[:, None]
    img[:, :, 2] = i % 256
    return img


def intrinsics(width, height):
    intr = rs.intrinsics()
    intr.width, intr.height = width, height
    intr.fx, intr.fy = FX * width, FY * height
    intr.ppx, intr.ppy = PPX * width, PPY * height
    intr.model = rs.distortion.brown_conrady
    intr.coeffs = COEFFS
    return intr


def video_stream(kind, uid, fmt, bpp, width, height, fps, intr):
    vs = rs.video_stream()
    vs.type, vs.index, vs.uid = kind, 0, uid
    vs.width, vs.height, vs.fps = width, height, fps
    vs.bpp, vs.fmt, vs.intrinsics = bpp, fmt, intr
    return vs


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", help="the .bag to write (replaced)")
    ap.add_argument("--frames", type=int, default=45)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--fps", type=int, default=30)
    ap.add_argument("--depth-unit", type=float, default=0.0001, help="metres per depth unit")
    ap.add_argument("--serial", default="000000000001", help="serial number recorded in the bag")
    args = ap.parse_args()
    if args.frames < 1 or args.width < 8 or args.height < 8 or args.fps < 1:
        sys.exit("make_test_bag: --frames, --fps must be >= 1 and the image at least 8x8")
    if os.path.exists(args.out):
        os.remove(args.out)
    w, h = args.width, args.height
    intr = intrinsics(w, h)

    dev = rs.software_device()
    dev.register_info(rs.camera_info.name, "taco synthetic RealSense")
    dev.register_info(rs.camera_info.serial_number, args.serial)
    depth_sensor = dev.add_sensor("Stereo Module")
    colour_sensor = dev.add_sensor("RGB Camera")
    depth_profile = depth_sensor.add_video_stream(
        video_stream(rs.stream.depth, 0, rs.format.z16, 2, w, h, args.fps, intr)
    ).as_video_stream_profile()
    colour_profile = colour_sensor.add_video_stream(
        video_stream(rs.stream.color, 1, rs.format.rgb8, 3, w, h, args.fps, intr)
    ).as_video_stream_profile()
    depth_sensor.add_read_only_option(rs.option.depth_units, args.depth_unit)
    identity = rs.extrinsics()
    identity.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    identity.translation = [0.0, 0.0, 0.0]
    depth_profile.register_extrinsics_to(colour_profile, identity)
    # Pair depth and colour frames by frame number, like a D400's matcher.
    dev.create_matcher(rs.matchers.dlr_c)

    recorder = rs.recorder(args.out, dev)
    depth_sensor.open(depth_profile)
    colour_sensor.open(colour_profile)
    sink = rs.syncer()
    depth_sensor.start(sink)
    colour_sensor.start(sink)

    t0_ms = time.time_ns() / 1e6
    period_ms = 1000.0 / args.fps
    stamps = []
    start = time.monotonic()
    for i in range(args.frames):
        delay = start + i / args.fps - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        ts = t0_ms + i * period_ms
        stamps.append(ts)
        for sensor, profile, pixels, bpp in (
            (depth_sensor, depth_profile, depth_raw(w, h, i), 2),
            (colour_sensor, colour_profile, colour(w, h, i), 3),
        ):
            f = rs.software_video_frame()
            f.pixels = pixels
            f.bpp = bpp
            f.stride = w * bpp
            f.timestamp = ts
            f.domain = rs.timestamp_domain.global_time
            f.frame_number = i + 1
            f.profile = profile
            sensor.on_video_frame(f)
        # Drain the syncer so that nothing queues up behind the recording.
        while sink.poll_for_frames():
            pass

    injected_s = time.monotonic() - start
    for s in (depth_sensor, colour_sensor):
        s.stop()
        s.close()
    recorder.pause()
    del recorder  # the bag is written out when the recorder goes
    if not os.path.exists(args.out) or os.path.getsize(args.out) == 0:
        sys.exit(f"make_test_bag: {args.out} was not written")

    json.dump(
        {
            "bag": args.out,
            "frames": args.frames,
            "fps": args.fps,
            "width": w,
            "height": h,
            "depth_unit": args.depth_unit,
            "serial": args.serial,
            "fx": intr.fx,
            "fy": intr.fy,
            "ppx": intr.ppx,
            "ppy": intr.ppy,
            "coeffs": list(intr.coeffs),
            "model": "brown_conrady",
            "first_stamp_ms": stamps[0],
            "period_ms": period_ms,
            "injected_s": injected_s,
            "bytes": os.path.getsize(args.out),
        },
        sys.stdout,
    )
    print()


if __name__ == "__main__":
    main()
