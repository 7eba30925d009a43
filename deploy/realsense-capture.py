"""Streams an Intel RealSense's colour and depth (aligned to colour) to
stdout for `robot-bridge camera serve --realsense`.

Usage: realsense-capture.py WIDTH HEIGHT FPS [SERIAL]

Stdout: one JSON line describing the stream (serial, width, height, the
colour camera's pinhole model fx fy cx cy, depth_scale in metres per
unit), then per frame one JSON line {"t_ms": ...} followed by
WIDTH*HEIGHT*3 bytes of RGB and WIDTH*HEIGHT*2 bytes of little-endian
16-bit depth units. Exit 3: no camera attached (or not the one named);
exit 4: pyrealsense2 missing. Errors go to stderr in words.
"""

import json
import sys


def main():
    if len(sys.argv) not in (4, 5):
        print(__doc__, file=sys.stderr)
        return 2
    width, height, fps = (int(a) for a in sys.argv[1:4])
    serial = sys.argv[4] if len(sys.argv) == 5 else None
    try:
        import pyrealsense2 as rs
    except ImportError as e:
        print(f"pyrealsense2 is not installed ({e}): run deploy/setup", file=sys.stderr)
        return 4
    devices = [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]
    if not devices:
        print("no RealSense camera attached (librealsense finds none on USB)", file=sys.stderr)
        return 3
    if serial is not None and serial not in devices:
        print(f"no RealSense camera {serial} attached; attached: {', '.join(devices)}", file=sys.stderr)
        return 3
    config = rs.config()
    if serial is not None:
        config.enable_device(serial)
    config.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
    config.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
    pipeline = rs.pipeline()
    profile = pipeline.start(config)
    try:
        align = rs.align(rs.stream.color)
        colour = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        depth_scale = profile.get_device().first_depth_sensor().get_depth_scale()
        out = sys.stdout.buffer
        header = {
            "serial": profile.get_device().get_info(rs.camera_info.serial_number),
            "width": colour.width,
            "height": colour.height,
            "fx": colour.fx,
            "fy": colour.fy,
            "cx": colour.ppx,
            "cy": colour.ppy,
            "depth_scale": depth_scale,
        }
        out.write((json.dumps(header) + "\n").encode())
        out.flush()
        while True:
            frames = align.process(pipeline.wait_for_frames())
            c, d = frames.get_color_frame(), frames.get_depth_frame()
            if not c or not d:
                continue
            out.write((json.dumps({"t_ms": frames.get_timestamp()}) + "\n").encode())
            out.write(bytes(memoryview(c.get_data())))
            out.write(bytes(memoryview(d.get_data())))
            out.flush()
    except (BrokenPipeError, KeyboardInterrupt):
        return 0
    finally:
        pipeline.stop()


if __name__ == "__main__":
    sys.exit(main())
