"""Render a .rrd in a headless Rerun viewer and save a screenshot (PNG), to check layouts without a display.

Needs a Vulkan driver; on Debian a software one is enough: ``apt-get install mesa-vulkan-drivers`` (lavapipe).
Uses Rerun's experimental ViewerClient API (0.41), so it is a development aid, not part of the package.

    /work/main/.venv/bin/python scripts/rerun_screenshot.py RUN.rrd OUT.png [--time 36.3] [--wait 25]
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rrd", type=Path)
    ap.add_argument("png", type=Path)
    ap.add_argument("--time", type=float, help="run time (s) to show, paused; default: the viewer's choice")
    ap.add_argument("--wait", type=float, default=25.0, help="seconds to let the viewer load (software rendering)")
    ap.add_argument("--port", type=int, default=9931)
    args = ap.parse_args()
    import rerun_cli
    from rerun.experimental import ViewerClient

    exe = Path(rerun_cli.__file__).with_name("rerun")
    viewer = ViewerClient.spawn(headless=True, port=args.port, hide_welcome_screen=True, executable_path=str(exe))
    try:
        viewer.open(str(args.rrd.resolve()))
        time.sleep(args.wait)
        if args.time is not None:
            viewer.set_time(timeline="t", duration=args.time, play_state="paused")
            time.sleep(1.0)
        viewer.save_screenshot(str(args.png.resolve()))
    finally:
        viewer.quit()
    print(args.png)


if __name__ == "__main__":
    main()
