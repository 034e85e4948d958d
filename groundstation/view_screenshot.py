"""`python -m groundstation.view_screenshot FLIGHT.mcap OUT.png`: a picture of the scene.

Logs the recording's scene to FLIGHT.rrd (`view_rerun.write_rrd`, with its blueprint), opens
it in Rerun's viewer in headless mode (its offscreen harness: no window, no X server; it
renders with the machine's wgpu adapter, Mesa's lavapipe Vulkan on a machine without a GPU),
puts the time cursor `--at` seconds into the flight (negative: before its end), pauses, saves
a screenshot and reduces it to a palette PNG. deploy/scripts/screenshot-view.sh records a
swarm and runs this; docs/view.md says what it needs.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rerun import Viewer

LOAD_TIMEOUT_S = 60.0
RENDER_WAIT_S = 3.0  # the software rasterizer's frames after the cursor moves


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m groundstation.view_screenshot",
                                description=__doc__.split("\n\n")[1] if __doc__ else None)
    p.add_argument("recording", type=Path, help="a recording (.mcap) made with --record")
    p.add_argument("out", type=Path, help="the picture to write (.png)")
    p.add_argument("--at", type=float, default=-1.0,
                   help="seconds after the flight's first frame; negative: before its last "
                        "(default -1)")
    p.add_argument("--size", default="1600x900", help="the viewer's size, WxH (default 1600x900)")
    p.add_argument("--colors", type=int, default=256,
                   help="palette size of the PNG (default 256; 0 keeps full colour)")
    p.add_argument("--port", type=int, default=9877, help="the viewer's gRPC port (default 9877)")
    p.add_argument("--renderer", default="vulkan", help="wgpu backend (default vulkan)")
    return p.parse_args(argv)


def wait_loaded(viewer: Viewer, timeline: str) -> tuple[int, int]:
    """(start, end) of `timeline` in ns once the viewer has loaded the recording."""
    deadline = time.monotonic() + LOAD_TIMEOUT_S
    while time.monotonic() < deadline:
        state = viewer.get_state()
        for rec in state.recordings:
            for t in rec.timelines:
                if t.name == timeline and not state.loading and t.start is not None \
                        and t.end is not None:
                    return int(t.start), int(t.end)
        time.sleep(0.5)
    raise TimeoutError(f"the viewer did not load a {timeline!r} timeline in {LOAD_TIMEOUT_S} s")


def cursor_ns(start: int, end: int, at_s: float) -> int:
    at = int(at_s * 1e9)
    return max(start, min(end, start + at if at >= 0 else end + at))


def screenshot(rrd: Path, out: Path, at_s: float, size: str, port: int, renderer: str) -> int:
    """Render `rrd` headless at `at_s`; returns the cursor's time in ns."""
    import numpy as np
    import rerun as rr

    from groundstation.view_rerun import TIMELINE

    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    viewer = rr.Viewer.spawn(headless=True, port=port, executable_path=exe,
                             hide_welcome_screen=True,
                             extra_args=["--renderer", renderer, "--window-size", size])
    try:
        viewer.open(str(rrd.resolve()))
        start, end = wait_loaded(viewer, TIMELINE)
        at = cursor_ns(start, end, at_s)
        viewer.set_time(TIMELINE, timestamp=np.datetime64(at, "ns"), play_state="paused")
        time.sleep(RENDER_WAIT_S)
        viewer.save_screenshot(str(out.resolve()))
    finally:
        viewer.quit()
    return at - start


def reduce_png(path: Path, colors: int) -> None:
    from PIL import Image

    if colors > 0:
        with Image.open(path) as img:
            small = img.convert("RGB").quantize(colors=colors)
        small.save(path, optimize=True)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        import rerun  # noqa: F401
    except ImportError:
        print("needs rerun-sdk: pip install -e '.[rerun]'", file=sys.stderr)
        return 2
    from groundstation.view_rerun import write_rrd

    if not args.recording.is_file():
        print(f"no recording at {args.recording}", file=sys.stderr)
        return 2
    rrd = args.recording.with_suffix(".rrd")
    print(f"wrote {rrd}: {write_rrd(args.recording, rrd)} scenes")
    try:
        at = screenshot(rrd, args.out, args.at, args.size, args.port, args.renderer)
    except (ConnectionError, TimeoutError) as exc:
        print(f"the viewer gave no picture ({exc}); its own output above says why. Without a "
              f"graphics adapter (`No graphics adapter was found`) install a Vulkan driver: "
              f"on a machine without a GPU, Mesa's lavapipe (Debian: mesa-vulkan-drivers)",
              file=sys.stderr)
        return 1
    reduce_png(args.out, args.colors)
    print(f"wrote {args.out} ({args.out.stat().st_size // 1024} kB), {at / 1e9:.1f} s into "
          f"the flight")
    return 0


if __name__ == "__main__":
    sys.exit(main())
