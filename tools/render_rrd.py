#!/usr/bin/env python3
"""Render a Rerun recording in the real Rerun viewer, headless, and write a PNG screenshot of each tab.

    python tools/render_rrd.py FILE.rrd --out DIR [--tabs flight,errors] [--size 1600x1000] [--scale 0.5]

Writes DIR/<tab>.png for each tab of the estimator's layout (`estimator.rerun_log.blueprint`: "flight",
"errors", "sensors", "innovations" and the recording's phase tabs), so a layout change can be checked as a
person sees it. Each tab is one run of the viewer of the installed rerun-sdk (`rerun FILE.rrd TAB.rbl`) with
the layout made active on that tab, captured with ImageMagick's `import` once the picture has stopped
changing; the phases and the 3-D camera come from the recording's "layout" property (written by
`RerunSink.close`). `--tabs as-recorded` writes DIR/as-recorded.png:
the recording opened with the layout stored in it, as a user opens it (also for recordings of other tools).

Needs an X display, a Vulkan driver and ImageMagick (xdotool moves the pointer out of the picture): with no DISPLAY set the script starts its own Xvfb (`Xvfb
-displayfd`, with `-extension Composite`) and runs the viewer with WGPU_BACKEND=vulkan (Mesa's lavapipe
works: `apt-get install xvfb mesa-vulkan-drivers imagemagick xdotool`). When they are missing it prints why and exits 77
(skipped). A bad argument exits 2 with a one-line message. The viewer on a software renderer is slow:
about half a minute to a few minutes per tab on two cores.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

SKIPPED = 77
AS_RECORDED = "as-recorded"
VULKAN_ICD_DIRS = ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d", "/usr/local/share/vulkan/icd.d")


class Skip(Exception):
    """A prerequisite (display server, Vulkan driver, viewer) is missing."""


class BadInput(Exception):
    """A mistake in the arguments (exit 2)."""


def rerun_viewer() -> str:
    """The viewer binary of the installed rerun-sdk."""
    from estimator.rerun_log import _rerun_cli

    exe = _rerun_cli()
    if shutil.which(exe) is None and not Path(exe).is_file():
        raise Skip("the rerun viewer is not installed (pip install rerun-sdk)")
    return exe


def check_vulkan() -> None:
    if os.environ.get("VK_ICD_FILENAMES") or os.environ.get("VK_DRIVER_FILES"):
        return
    if not any(glob.glob(os.path.join(d, "*.json")) for d in VULKAN_ICD_DIRS):
        raise Skip("no Vulkan driver found (apt-get install mesa-vulkan-drivers)")


@contextmanager
def display(width: int, height: int):
    """The X display to use: $DISPLAY when set, else an Xvfb started here (and stopped at the end)."""
    if os.environ.get("DISPLAY"):
        yield os.environ["DISPLAY"]
        return
    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        raise Skip("no DISPLAY and no Xvfb (apt-get install xvfb)")
    r, w = os.pipe()
    proc = subprocess.Popen([xvfb, "-displayfd", str(w), "-screen", "0", f"{width + 64}x{height + 64}x24",
                             "-extension", "Composite", "-nolisten", "tcp"], pass_fds=(w,),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(w)
    try:
        with os.fdopen(r) as fh:
            num = fh.readline().strip()
        if not num:
            raise Skip(f"Xvfb did not start (exit code {proc.poll()})")
        yield f":{num}"
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


def read_layout(rrd: Path) -> tuple[str, dict, tuple | None]:
    """(application id, phases {name: (t0 s, t1 s)}, eye (position, look target) or None) of a recording."""
    from rerun.chunk import RrdReader

    try:
        reader = RrdReader(str(rrd))
        stores = reader.recordings()
    except Exception as exc:  # rerun raises on a file that is not a recording
        raise BadInput(f"{rrd}: not a Rerun recording ({' '.join(str(exc).split())[:200]})") from None
    if not stores:
        raise BadInput(f"{rrd}: holds no recording")
    app_id = stores[0].application_id
    phases, eye = {}, None
    from estimator.rerun_log import read_layout_property

    layout = read_layout_property(rrd)
    if layout:
        phases = {k: tuple(v) for k, v in layout.get("phases", {}).items()}
        if layout.get("eye"):
            eye = tuple(layout["eye"])
    return app_id, phases, eye


def _grab(png: Path, w: int, h: int, env: dict) -> None:
    """A screenshot of the viewer's window (at the top left of the display: there is no window manager)."""
    subprocess.run(["import", "-window", "root", "-crop", f"{w}x{h}+0+0", "+repage", str(png)], env=env, check=True,
                   capture_output=True, timeout=60)


def _differing_pixels(a: Path, b: Path) -> int:
    r = subprocess.run(["compare", "-metric", "AE", str(a), str(b), "null:"], capture_output=True, text=True)
    try:
        return int(float(r.stderr.split()[0]))
    except (IndexError, ValueError):
        return 1 << 30


def shoot(viewer: str, rrd: Path, rbl: Path | None, png: Path, w: int, h: int, env: dict, timeout_s: float,
          poll_s: float = 5.0) -> None:
    """Open the recording (with the layout rbl) in the viewer, wait until its picture is still (the viewer
    loads and lays out the data over several seconds; its own --screenshot-to fires before the plots have
    all their data), save it as png and close the viewer."""
    cmd = [viewer, "--port", "auto", "--hide-welcome-screen", "--window-size", f"{w}x{h}", str(rrd)]
    cmd += [str(rbl)] if rbl else []
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    prev, cur = png.with_suffix(".prev.png"), png.with_suffix(".cur.png")
    t0 = time.monotonic()
    still = 0
    try:
        while True:
            time.sleep(poll_s)
            if proc.poll() is not None:
                err = " ".join(proc.stderr.read().split())[-300:]
                raise RuntimeError(f"the viewer stopped for {png.name} (exit code {proc.returncode}): {err}")
            if shutil.which("xdotool"):  # the pointer off the window: no hover highlight in the picture
                subprocess.run(["xdotool", "mousemove", str(w + 40), str(h + 40)], env=env, capture_output=True)
            _grab(cur, w, h, env)
            # still: under 0.05 % of the pixels changed over two polls in a row (the first 10 s never count)
            if prev.exists() and time.monotonic() - t0 > 10.0 and _differing_pixels(prev, cur) < 5e-4 * w * h:
                still += 1
                if still >= 2:
                    os.replace(cur, png)
                    break
            else:
                still = 0
            os.replace(cur, prev)
            if time.monotonic() - t0 > timeout_s:
                raise RuntimeError(f"the viewer's picture did not settle within {timeout_s:.0f} s for {png.name}")
    finally:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=20)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        proc.stderr.close()
        for f in (prev, cur):
            f.unlink(missing_ok=True)


def shrink(png: Path, scale: float) -> None:
    """Scale a screenshot and write it as a palette PNG (a quarter of the size of a full-colour one)."""
    args = ["convert", str(png)] + (["-resize", f"{scale * 100:g}%"] if scale != 1.0 else [])
    subprocess.run(args + ["-colors", "256", f"PNG8:{png}"], check=True, capture_output=True)


def parse_args(argv):
    ap = argparse.ArgumentParser(prog="render_rrd.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("rrd", type=Path, help="the recording (.rrd)")
    ap.add_argument("--out", type=Path, required=True, help="folder for the PNGs (created)")
    ap.add_argument("--tabs", default=None,
                    help="comma-separated tab names, or as-recorded for the stored layout (default: every tab)")
    ap.add_argument("--size", default="1600x1000", help="viewer window in logical points, WxH (default 1600x1000)")
    ap.add_argument("--scale", type=float, default=1.0, help="scale of the saved PNG (default 1)")
    ap.add_argument("--timeout", type=float, default=900.0,
                    help="seconds allowed per screenshot for the picture to settle (default 900)")
    return ap.parse_args(argv)


def run(args) -> list[Path]:
    from estimator.rerun_log import blueprint, tab_names

    if not args.rrd.is_file():
        raise BadInput(f"{args.rrd}: no such recording")
    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
        if w < 200 or h < 200:
            raise ValueError
    except ValueError:
        raise BadInput(f"--size {args.size!r}: expected WIDTHxHEIGHT, at least 200x200 (e.g. 1600x1000)") from None
    if not 0.05 <= args.scale <= 1.0:
        raise BadInput(f"--scale {args.scale}: expected a factor from 0.05 to 1")
    app_id, phases, eye = read_layout(args.rrd)
    names = tab_names(phases)
    wanted = names if not args.tabs else [t.strip() for t in args.tabs.split(",") if t.strip()]
    for t in wanted:
        if t not in names and t != AS_RECORDED:
            raise BadInput(f"--tabs: no tab {t!r} in this recording's layout (tabs: {', '.join(names)}, "
                           f"or {AS_RECORDED})")
    viewer = rerun_viewer()
    check_vulkan()
    for tool, package in (("import", "imagemagick"), ("compare", "imagemagick"), ("convert", "imagemagick")):
        if shutil.which(tool) is None:
            raise Skip(f"{tool} not found (apt-get install {package})")
    args.out.mkdir(parents=True, exist_ok=True)
    written = []
    with display(w, h) as disp, tempfile.TemporaryDirectory() as td:
        env = dict(os.environ, DISPLAY=disp, WGPU_BACKEND=os.environ.get("WGPU_BACKEND", "vulkan"))
        for name in wanted:
            index = names.index(name) if name in names else None
            png = args.out / f"{name}.png"
            rbl = None
            if index is not None:
                rbl = Path(td) / f"{index}.rbl"
                blueprint(phases, eye, active_tab=index).save(app_id, str(rbl))
            shoot(viewer, args.rrd, rbl, png, w, h, env, args.timeout)
            shrink(png, args.scale)
            written.append(png)
            print(f"render_rrd: {png}", flush=True)
    return written


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        run(args)
    except BadInput as exc:
        print(f"render_rrd: {exc}", file=sys.stderr)
        return 2
    except Skip as exc:
        print(f"render_rrd: skipped: {exc}", file=sys.stderr)
        return SKIPPED
    except RuntimeError as exc:
        print(f"render_rrd: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
