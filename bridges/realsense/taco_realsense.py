"""taco's RealSense node: an Intel RealSense RGB-D camera (or a recording of one) onto the taco
bus, the way `taco sim` publishes its cameras.

    taco/<robot>/camera/<name>/rgb          foxglove.RawImage rgb8, every frame (30 Hz)
    taco/<robot>/camera/<name>/depth        foxglove.RawImage 16UC1, millimetres, aligned to colour
    taco/<robot>/camera/<name>/calibration  foxglove.CameraCalibration, once a second
    taco/<robot>/camera/<name>/extrinsics   foxglove.FrameTransform (--extrinsics), once a second

Pipeline: colour rgb8 + depth z16 at --width x --height, --fps; depth aligned to colour
(rs.align), so both images share the colour stream's intrinsics, which become the
CameraCalibration (frame `<name>_optical`). Depth is converted from device units to
millimetres with the device's depth unit (depth_sensor.get_depth_scale(), metres per unit):
mm = floor(raw * unit * 1000 + 0.5), 0 stays 0 (no return), clipped at 65535.

Stamps: each image carries its own frame's timestamp (ms -> ns; the aligned depth keeps the
depth frame's), calibration and extrinsics the colour frame's. In the global time domain
(turned on here where the camera supports it) librealsense has already mapped the camera's
hardware clock onto the host's system clock, so the stamp is the capture time (the middle of
the exposure when the camera sends frame metadata) on the host's wall clock, which taco's own
stamps (taco_proto::now_ns) follow, without the USB and processing delay of an arrival stamp.
The system_time domain is host time too (the frame's arrival). Only with hardware_clock (no
global time) are frames stamped with the host clock on arrival instead, with a warning.
--playback shifts the recorded stamps by one constant so that the first frame is stamped now:
the spacing is the recording's, the times are today's.

Extrinsics file (JSON, or TOML when the name ends in .toml): the camera's pose in its parent
frame, parent_from_optical (optical frame: z forward, x right, y down):

    {"parent": "base", "pos_m": [0.05, -0.75, 0.85], "quat_xyzw": [0.0, 0.0, 0.0, 1.0]}

`parent` is "base" (a fixed camera) or "tcp" (a camera on the hand); the quaternion must be unit
(within 1e-3). One file may hold several cameras as tables named by camera
({"static": {...}, "gripper": {...}}, or [static] / [gripper] in TOML); --camera picks one.

    python taco_realsense.py --camera static --serial 123456789012 --extrinsics rig.toml
    python taco_realsense.py --camera static --playback recording.db3 --zenoh-connect tcp/127.0.0.1:7447

Bus flags and their environment variables are those of every taco node; with no endpoint the
node listens on tcp/127.0.0.1:7447, or connects to it as a client when another node holds it.
Exit status: 0 at the end of a playback or on Ctrl-C, 2 for bad flags, files or a missing
camera, 1 when the camera or the bus fails while running.
"""

import argparse
import json
import math
import os
import re
import signal
import sys
import time

import numpy as np
import pyrealsense2 as rs
import zenoh
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

ENC_RAW_IMAGE = "application/protobuf;foxglove.RawImage"
ENC_CALIBRATION = "application/protobuf;foxglove.CameraCalibration"
ENC_TRANSFORM = "application/protobuf;foxglove.FrameTransform"
PARENTS = ("base", "tcp")
SIZES = ((1280, 720), (640, 480))
META_PERIOD_S = 1.0
# taco_proto::keys::validate_id
MAX_ID_LEN = 128


class Fatal(Exception):
    """A problem the node cannot run with: printed and exit status `code`."""

    def __init__(self, message, code=2):
        super().__init__(message)
        self.code = code


def log(msg):
    print(f"taco-realsense: {msg}", file=sys.stderr, flush=True)


def validate_id(kind, value):
    """The same rule as taco_proto::keys::validate_id: one safe key segment."""
    reason = None
    if not value:
        reason = "is empty"
    elif len(value.encode()) > MAX_ID_LEN:
        reason = f"is longer than {MAX_ID_LEN} bytes"
    elif "/" in value:
        reason = "contains '/', which would add key levels"
    elif re.search(r"[*$?#]", value):
        reason = "contains one of * $ ? #, which are key-expression syntax"
    elif any(c.isspace() or not c.isprintable() for c in value):
        reason = "contains whitespace or control characters"
    if reason:
        raise Fatal(f"{kind} {value!r} {reason}")
    return value


class Keys:
    """proto/src/keys.rs: `<namespace>/<robot>/camera/<camera>/<topic>`."""

    def __init__(self, namespace, robot, camera):
        self.prefix = "/".join(
            [validate_id("namespace", namespace), validate_id("robot", robot), "camera", validate_id("camera", camera)]
        )
        self.alive = f"{namespace}/alive/realsense/{validate_id('instance', f'{robot}-{camera}')}"

    def camera(self, topic):
        return f"{self.prefix}/{topic}"


# ---------------------------------------------------------------------------------------------
# Extrinsics file


def load_extrinsics(path, camera):
    """(parent, [x, y, z], [qx, qy, qz, qw]) from the file, or Fatal with what is wrong."""
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except OSError as e:
        raise Fatal(f"--extrinsics {path}: {e.strerror}") from None
    try:
        if path.lower().endswith(".toml"):
            import tomllib

            doc = tomllib.loads(raw.decode("utf-8"))
        else:
            doc = json.loads(raw)
    except (ValueError, UnicodeDecodeError) as e:
        raise Fatal(f"--extrinsics {path}: not valid {'TOML' if path.lower().endswith('.toml') else 'JSON'}: {e}") from None
    if not isinstance(doc, dict):
        raise Fatal(f"--extrinsics {path}: expected an object")
    if "parent" not in doc:
        if camera not in doc:
            raise Fatal(f"--extrinsics {path}: neither a camera's extrinsics nor a table named {camera!r} (has {sorted(doc)})")
        doc = doc[camera]
        if not isinstance(doc, dict):
            raise Fatal(f"--extrinsics {path}: {camera!r} is not a table")
    where = f"--extrinsics {path}"
    unknown = sorted(set(doc) - {"parent", "pos_m", "quat_xyzw", "comment"})
    if unknown:
        raise Fatal(f"{where}: unknown keys {unknown}; expected parent, pos_m, quat_xyzw (and comment)")
    parent = doc.get("parent")
    if parent not in PARENTS:
        raise Fatal(f"{where}: parent is {parent!r}; must be \"base\" or \"tcp\"")

    def numbers(key, n):
        v = doc.get(key)
        if (
            not isinstance(v, list)
            or len(v) != n
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)
        ):
            raise Fatal(f"{where}: {key} must be {n} finite numbers, is {v!r}")
        return [float(x) for x in v]

    pos = numbers("pos_m", 3)
    quat = numbers("quat_xyzw", 4)
    norm = math.sqrt(sum(q * q for q in quat))
    if abs(norm - 1.0) > 1e-3:
        raise Fatal(f"{where}: quat_xyzw has norm {norm:.6f}; must be a unit quaternion")
    quat = [q / norm for q in quat]
    return parent, pos, quat


# ---------------------------------------------------------------------------------------------
# Messages


def set_stamp(ts, stamp_ns):
    ts.seconds = stamp_ns // 1_000_000_000
    ts.nanos = stamp_ns % 1_000_000_000


def raw_image(stamp_ns, frame_id, width, height, encoding, bpp, data):
    m = RawImage()
    set_stamp(m.timestamp, stamp_ns)
    m.frame_id = frame_id
    m.width, m.height = width, height
    m.encoding = encoding
    m.step = width * bpp
    m.data = data
    return m.SerializeToString()


def distortion(intr):
    """(distortion_model, D) of librealsense intrinsics, as ROS / Foxglove name them."""
    coeffs = [float(c) for c in intr.coeffs]
    model = intr.model
    if model in (rs.distortion.none, rs.distortion.brown_conrady, rs.distortion.modified_brown_conrady):
        return "plumb_bob", coeffs[:5]
    if model == rs.distortion.inverse_brown_conrady:
        if any(coeffs):
            log("warning: the colour stream reports inverse Brown-Conrady coefficients; published as plumb_bob")
        return "plumb_bob", coeffs[:5]
    if model == rs.distortion.kannala_brandt4:
        return "equidistant", coeffs[:4]
    log(f"warning: distortion model {model} has no ROS name; published as plumb_bob with its coefficients")
    return "plumb_bob", coeffs[:5]


def calibration(stamp_ns, frame_id, intr):
    m = CameraCalibration()
    set_stamp(m.timestamp, stamp_ns)
    m.frame_id = frame_id
    m.width, m.height = intr.width, intr.height
    m.distortion_model, d = distortion(intr)
    m.D.extend(d)
    fx, fy, cx, cy = float(intr.fx), float(intr.fy), float(intr.ppx), float(intr.ppy)
    m.K.extend([fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0])
    m.R.extend([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])
    m.P.extend([fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0])
    return m.SerializeToString()


def transform(stamp_ns, frame_id, extrinsics):
    parent, pos, quat = extrinsics
    m = FrameTransform()
    set_stamp(m.timestamp, stamp_ns)
    m.parent_frame_id = parent
    m.child_frame_id = frame_id
    m.translation.x, m.translation.y, m.translation.z = pos
    m.rotation.x, m.rotation.y, m.rotation.z, m.rotation.w = quat
    return m.SerializeToString()


def depth_unit_mm(scale_m):
    """Millimetres per depth unit. The device reports a float32 (0.0001 reads back as
    9.99999974738e-05); its shortest decimal form is the unit that was set."""
    return float(str(np.float32(scale_m))) * 1000.0


def depth_to_mm(raw, mm_per_unit):
    """z16 device units -> 16UC1 millimetres, rounded half up, 0 kept as no return."""
    if mm_per_unit == 1.0:
        return raw
    mm = np.floor(raw.astype(np.float64) * mm_per_unit + 0.5)
    return np.clip(mm, 0, 65535).astype(np.uint16)


def colour_to_rgb8(frame):
    """(h, w, 3) uint8 RGB of a colour frame, whichever byte order it was recorded in."""
    fmt = frame.get_profile().format()
    img = np.asanyarray(frame.get_data())
    if fmt == rs.format.rgb8:
        return img
    if fmt == rs.format.bgr8:
        return img[:, :, ::-1]
    if fmt == rs.format.rgba8:
        return img[:, :, :3]
    if fmt == rs.format.bgra8:
        return img[:, :, 2::-1]
    raise ValueError(f"colour format {fmt} is not rgb8, bgr8, rgba8 or bgra8")


# ---------------------------------------------------------------------------------------------
# The bus


def zenoh_config(args):
    conf = zenoh.Config.from_file(args.zenoh_config) if args.zenoh_config else zenoh.Config()
    mode = args.zenoh_mode or (None if args.zenoh_config else "peer")
    if mode:
        conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "true" if args.zenoh_multicast else "false")
    if args.zenoh_listen:
        conf.insert_json5("listen/endpoints", json.dumps(args.zenoh_listen))
    if args.zenoh_connect:
        conf.insert_json5("connect/endpoints", json.dumps(args.zenoh_connect))
    return conf


def open_session(args):
    """As bus/src/config.rs: explicit endpoints or a config file are used as given; with none,
    listen on the auto endpoint, or connect to it as a client when it is taken."""
    try:
        if args.zenoh_listen or args.zenoh_connect or args.zenoh_config:
            return zenoh.open(zenoh_config(args))
        endpoint = args.zenoh_auto_endpoint
        try:
            args.zenoh_listen = [endpoint]
            session = zenoh.open(zenoh_config(args))
            log(f"bus: listening on {endpoint} (first node on this host)")
            return session
        except zenoh.ZError as listen_err:
            args.zenoh_listen, args.zenoh_connect, args.zenoh_mode = [], [endpoint], "client"
            try:
                session = zenoh.open(zenoh_config(args))
            except zenoh.ZError as connect_err:
                raise Fatal(
                    f"could neither listen on {endpoint} ({listen_err}) nor connect to it ({connect_err}); "
                    "pass --zenoh-listen or --zenoh-connect"
                ) from None
            log(f"bus: connected to {endpoint} as a client")
            return session
    except zenoh.ZError as e:
        raise Fatal(f"cannot open the Zenoh session: {e}") from None


def list_arg(value):
    return [v for v in value.split(",") if v]


# ---------------------------------------------------------------------------------------------
# The camera


def pipeline_config(args):
    """The rs.config of the camera of --serial, or of the recording (checked, not started)."""
    cfg = rs.config()
    if args.playback:
        if not os.path.isfile(args.playback):
            raise Fatal(f"--playback {args.playback}: no such file")
        cfg.enable_device_from_file(args.playback, repeat_playback=False)
        # A recording has the streams it has: any size, any colour byte order.
        cfg.enable_stream(rs.stream.depth)
        cfg.enable_stream(rs.stream.color)
        return cfg
    devices = {d.get_info(rs.camera_info.serial_number): d for d in rs.context().query_devices()}
    if not devices:
        raise Fatal("no RealSense camera found (is it plugged in, on USB 3, and not used by another program?)")
    if args.serial is None and len(devices) > 1:
        raise Fatal(f"{len(devices)} RealSense cameras found ({', '.join(sorted(devices))}); choose one with --serial")
    if args.serial is not None and args.serial not in devices:
        raise Fatal(f"no RealSense camera with serial {args.serial} (found: {', '.join(sorted(devices))})")
    serial = args.serial or next(iter(devices))
    for s in devices[serial].query_sensors():
        if s.supports(rs.option.global_time_enabled):
            try:
                s.set_option(rs.option.global_time_enabled, 1)
            except RuntimeError as e:
                log(f"warning: could not turn on global time on {s.get_info(rs.camera_info.name)}: {e}")
    cfg.enable_device(serial)
    cfg.enable_stream(rs.stream.depth, args.width, args.height, rs.format.z16, args.fps)
    cfg.enable_stream(rs.stream.color, args.width, args.height, rs.format.rgb8, args.fps)
    return cfg


def start_pipeline(args, cfg):
    """(pipeline, profile, playback or None), started."""
    pipeline = rs.pipeline()
    try:
        profile = pipeline.start(cfg)
    except RuntimeError as e:
        if args.playback:
            raise Fatal(f"--playback {args.playback}: cannot play it as depth + colour: {e}") from None
        raise Fatal(f"cannot start depth z16 + colour rgb8 at {args.width}x{args.height} {args.fps} Hz: {e}") from None
    playback = None
    if args.playback:
        playback = profile.get_device().as_playback()
        playback.set_real_time(True)
    return pipeline, profile, playback


class Stamper:
    """Frame timestamp (ms, in its domain) -> stamp_ns on the host's wall clock."""

    def __init__(self, playback):
        self.playback = playback
        self.offset_ns = None
        self.warned = False

    def __call__(self, frame):
        domain = frame.get_frame_timestamp_domain()
        if domain == rs.timestamp_domain.hardware_clock:
            if not self.warned:
                log("warning: frames carry the camera's hardware clock (no global time); stamped on arrival")
                self.warned = True
            return time.time_ns()
        stamp = int(round(frame.get_timestamp() * 1e6))
        if self.playback:
            if self.offset_ns is None:
                self.offset_ns = time.time_ns() - stamp
            stamp += self.offset_ns
        return max(stamp, 0)


def describe(args, profile):
    """(millimetres per depth unit, colour intrinsics) of the started pipeline, logged."""
    device = profile.get_device()
    try:
        unit_m = device.first_depth_sensor().get_depth_scale()
    except RuntimeError as e:
        raise Fatal(f"the device reports no depth unit: {e}") from None
    mm_per_unit = depth_unit_mm(unit_m)
    colour_profile = profile.get_stream(rs.stream.color).as_video_stream_profile()
    intr = colour_profile.get_intrinsics()

    def info(what):
        return device.get_info(what) if device.supports(what) else "?"

    source = f"playing {args.playback}" if args.playback else "camera"
    log(
        f"{source}: {info(rs.camera_info.name)} {info(rs.camera_info.serial_number)}, colour {intr.width}x{intr.height}"
        f" {colour_profile.format()} @ {colour_profile.fps()} Hz, depth unit {mm_per_unit:g} mm"
    )
    return mm_per_unit, intr


def stream_frames(args, keys, extrinsics, pipeline, profile, playback, pubs, stop):
    """Publishes framesets until the recording ends or `stop` is set; the counts."""
    rgb_pub, depth_pub, calib_pub, extr_pub = pubs
    frame_id = f"{args.camera}_optical"
    mm_per_unit, intr = describe(args, profile)
    align = rs.align(rs.stream.color)
    stamper = Stamper(playback is not None)
    stats = {"frames": 0, "timeouts": 0, "bad_frames": 0}
    last_meta = None
    timeout_ms = int(args.frame_timeout_s * 1000)
    log(f"publishing {keys.prefix}/{{rgb,depth,calibration{',extrinsics' if extrinsics else ''}}}")
    while not stop:
        try:
            ok, frames = pipeline.try_wait_for_frames(timeout_ms)
        except RuntimeError as e:
            ok, frames = False, None
            log(f"waiting for frames failed: {e}")
        if not ok:
            if playback is not None and playback.current_status() == rs.playback_status.stopped:
                break
            stats["timeouts"] += 1
            log(f"no frames for {args.frame_timeout_s:g} s (timeout {stats['timeouts']}); waiting")
            continue
        try:
            aligned = align.process(frames)
            colour = aligned.get_color_frame()
            depth = aligned.get_depth_frame()
            if not colour or not depth:
                raise ValueError("a frameset without both colour and depth")
            stamp = stamper(colour)
            depth_stamp = stamper(depth)
            rgb = np.ascontiguousarray(colour_to_rgb8(colour))
            mm = np.ascontiguousarray(depth_to_mm(np.asanyarray(depth.get_data()), mm_per_unit), dtype="<u2")
            h, w = rgb.shape[:2]
            if rgb.shape != (h, w, 3) or mm.shape != (h, w):
                raise ValueError(f"aligned depth is {mm.shape}, colour {rgb.shape}")
            now = time.monotonic()
            if last_meta is None or now - last_meta >= META_PERIOD_S:
                last_meta = now
                calib_pub.put(calibration(stamp, frame_id, intr))
                if extrinsics:
                    extr_pub.put(transform(stamp, frame_id, extrinsics))
            rgb_pub.put(raw_image(stamp, frame_id, w, h, "rgb8", 3, rgb.tobytes()))
            depth_pub.put(raw_image(depth_stamp, frame_id, w, h, "16UC1", 2, mm.tobytes()))
            stats["frames"] += 1
        except (RuntimeError, ValueError, zenoh.ZError) as e:
            stats["bad_frames"] += 1
            log(f"frame skipped: {e}")
    return stats


def run(args):
    keys = Keys(args.namespace, args.robot, args.camera)
    extrinsics = load_extrinsics(args.extrinsics, args.camera) if args.extrinsics else None
    if extrinsics is None:
        log("warning: no --extrinsics: the camera's pose is not published")
    cfg = pipeline_config(args)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(True))
    session = open_session(args)
    stats = None
    try:
        token = session.liveliness().declare_token(keys.alive)
        stream = dict(congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.DATA_HIGH, express=False)
        status = dict(congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.DATA_LOW, express=False)
        pubs = (
            session.declare_publisher(keys.camera("rgb"), encoding=zenoh.Encoding(ENC_RAW_IMAGE), **stream),
            session.declare_publisher(keys.camera("depth"), encoding=zenoh.Encoding(ENC_RAW_IMAGE), **stream),
            session.declare_publisher(keys.camera("calibration"), encoding=zenoh.Encoding(ENC_CALIBRATION), **status),
            session.declare_publisher(keys.camera("extrinsics"), encoding=zenoh.Encoding(ENC_TRANSFORM), **status),
        )
        # Let the session connect before the first frame (a recording starts when started).
        time.sleep(args.start_delay_s)
        pipeline, profile, playback = start_pipeline(args, cfg)
        try:
            stats = stream_frames(args, keys, extrinsics, pipeline, profile, playback, pubs, stop)
        except KeyboardInterrupt:
            pass
        finally:
            pipeline.stop()
        time.sleep(0.2)  # the last samples in flight
        token.undeclare()
    except KeyboardInterrupt:
        pass
    except zenoh.ZError as e:
        raise Fatal(f"the bus failed: {e}", code=1) from None
    finally:
        session.close()
    if stats is None:
        return 0
    log(f"stopped: {stats['frames']} frames published, {stats['timeouts']} timeouts, {stats['bad_frames']} frames skipped")
    print(json.dumps(stats), flush=True)
    return 0


def parse_args(argv=None):
    env = os.environ.get
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--camera", required=True, help="taco camera name, e.g. static or gripper (key segment)")
    ap.add_argument("--serial", help="the camera's serial number (default: the only camera connected)")
    ap.add_argument("--playback", metavar="FILE", help="play a recording (.db3, or a legacy .bag) instead of a camera")
    ap.add_argument("--extrinsics", metavar="FILE", help="the camera's pose in base or tcp (JSON, or .toml)")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--fps", type=int, default=30)
    ap.add_argument("--frame-timeout-s", type=float, default=1.0, help="wait for a frame this long before logging it")
    ap.add_argument("--start-delay-s", type=float, default=0.5, help="let the session connect before the first frame")
    ap.add_argument("--namespace", default=env("TACO_NAMESPACE", "taco"))
    ap.add_argument("--robot", default=env("TACO_ROBOT", "r1"))
    ap.add_argument("--zenoh-mode", choices=["peer", "client", "router"], default=env("TACO_ZENOH_MODE"))
    ap.add_argument("--zenoh-listen", type=list_arg, default=list_arg(env("TACO_ZENOH_LISTEN", "")))
    ap.add_argument("--zenoh-connect", type=list_arg, default=list_arg(env("TACO_ZENOH_CONNECT", "")))
    ap.add_argument("--zenoh-config", default=env("TACO_ZENOH_CONFIG"))
    ap.add_argument("--zenoh-multicast", action="store_true", default=bool(env("TACO_ZENOH_MULTICAST")))
    ap.add_argument("--zenoh-auto-endpoint", default=env("TACO_ZENOH_AUTO_ENDPOINT", "tcp/127.0.0.1:7447"))
    args = ap.parse_args(argv)
    if not args.playback and (args.width, args.height) not in SIZES:
        ap.error(f"--width/--height {args.width}x{args.height}: use 1280x720 or 640x480")
    if args.fps != 30 and not args.playback:
        log(f"warning: --fps {args.fps}; taco's cameras run at 30")
    if not 1 <= args.fps <= 90:
        ap.error("--fps must be within 1..=90")
    if not args.frame_timeout_s > 0:
        ap.error("--frame-timeout-s must be positive")
    return args


def main(argv=None):
    try:
        args = parse_args(argv)
        return run(args)
    except Fatal as e:
        log(f"error: {e}")
        return e.code
    except KeyboardInterrupt:
        return 0


if __name__ == "__main__":
    sys.exit(main())
