"""Writes depth frames as a RealSense recording (a ROS 2 bag, .db3, the format librealsense 2.5x
records), as realsense-viewer records a camera:
librealsense's software device (one depth sensor, Z16, the given intrinsics, depth in mm) wrapped
by its recorder. The frames come from a raw file of N x height x width little-endian uint16 mm.
Used by handtree's RealSense tests (crates/handtree/tests/live_realsense.rs); needs PyPI's
pyrealsense2 and numpy.

    python scripts/write_realsense_bag.py FRAMES.u16 OUT.db3 --width 640 --height 480 \
        --fx 588.0 --fy 587.1 --cx 320 --cy 240 --fps 30
"""

import argparse
import os
import sys

import numpy as np
import pyrealsense2 as rs


def main():
    a = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    a.add_argument("frames")
    a.add_argument("out")
    for name in ["width", "height", "fps"]:
        a.add_argument("--" + name, type=int, required=True)
    for name in ["fx", "fy", "cx", "cy"]:
        a.add_argument("--" + name, type=float, required=True)
    args = a.parse_args()
    raw = np.fromfile(args.frames, dtype="<u2")
    size = args.width * args.height
    if raw.size == 0 or raw.size % size:
        sys.exit(f"{args.frames}: {raw.size} values are not whole {args.width}x{args.height} frames")
    frames = raw.reshape(-1, args.height, args.width)

    device = rs.software_device()
    sensor = device.add_sensor("Depth")
    intrinsics = rs.intrinsics()
    intrinsics.width, intrinsics.height = args.width, args.height
    intrinsics.fx, intrinsics.fy, intrinsics.ppx, intrinsics.ppy = args.fx, args.fy, args.cx, args.cy
    intrinsics.model = rs.distortion.none
    intrinsics.coeffs = [0.0] * 5
    stream = rs.video_stream()
    stream.type, stream.index, stream.uid = rs.stream.depth, 0, 0
    stream.width, stream.height, stream.fps = args.width, args.height, args.fps
    stream.bpp, stream.fmt, stream.intrinsics = 2, rs.format.z16, intrinsics
    profile = sensor.add_video_stream(stream)
    sensor.add_read_only_option(rs.option.depth_units, 0.001)

    if not args.out.endswith(".db3"):
        sys.exit(f"{args.out}: librealsense records ROS 2 bags, whose name ends in .db3")
    partial = args.out[: -len(".db3")] + ".partial.db3"
    recorder = rs.recorder(partial, device)
    recorded = recorder.query_sensors()[0]
    recorded.open(profile)
    recorded.start(lambda frame: None)
    for k, depth in enumerate(frames):
        frame = rs.software_video_frame()
        frame.pixels = np.ascontiguousarray(depth)
        frame.stride, frame.bpp = 2 * args.width, 2
        frame.timestamp = k * 1000.0 / args.fps
        frame.domain = rs.timestamp_domain.hardware_clock
        frame.frame_number = k + 1
        frame.profile = profile.as_video_stream_profile()
        sensor.on_video_frame(frame)
    recorded.stop()
    recorded.close()
    del recorded, recorder
    os.replace(partial, args.out)
    print(f"wrote {args.out}: {len(frames)} frames, {args.width}x{args.height} at {args.fps} frames/s")


if __name__ == "__main__":
    main()
