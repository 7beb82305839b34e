"""Screenshots of the running app for the README: ``python -m oidviz.app.screenshot``.

Starts ``oidviz serve`` on free loopback ports in a subprocess (a throw-away sessions folder and
a copy of the dataset, so no project file is written beside the real one), opens it in
headless Debian chromium through Python playwright (``executable_path=/usr/bin/chromium`` with
:data:`CHROMIUM_ARGS`, software WebGL; never ``playwright install``), picks a trial, and
saves ``<out>/app.png`` (viser GUI + 3D fly) and ``<out>/rerun.png`` (the bundled rerun web
viewer showing that trial). Needs ``/usr/bin/chromium`` and ``playwright`` (test extra).

Usage::

    python -m oidviz.app.screenshot [--dataset D.h5] [--trial ID] [--out DIR]
"""

from __future__ import annotations

import argparse
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path

from oidviz.app.launch import ServeProcess

CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


def main(argv: list[str] | None = None) -> int:
    """Start the app, pick a trial, and save the two screenshots.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv[1:]``): ``--dataset`` (HDF5 file, default
        the shipped one), ``--trial`` (id; default the first trial with an accepted
        segment), ``--out`` (folder for ``app.png`` and ``rerun.png``, default
        ``test-artifacts``), ``--chromium`` (the browser binary, default
        ``/usr/bin/chromium``).

    Returns
    -------
    int
        Process exit code: 0 when both screenshots were written.
    """
    from oidviz.io import default_dataset_path, read_summary

    ap = argparse.ArgumentParser(prog="python -m oidviz.app.screenshot")
    ap.add_argument("--dataset", default=str(default_dataset_path()))
    ap.add_argument("--trial", default=None, help="trial id (default: first with a segment)")
    ap.add_argument("--out", default="test-artifacts")
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    args = ap.parse_args(argv)
    from playwright.sync_api import sync_playwright

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="oidviz-shot-"))
    ds = tmp / Path(args.dataset).name
    shutil.copy(args.dataset, ds)
    summary = read_summary(ds)
    tid = args.trial or next(
        (s["trial_id"] for s in summary if s["n_straight_segments"]), summary[0]["trial_id"]
    )
    srv = ServeProcess(ds, tmp / "sessions")
    info = srv.info
    try:
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=args.chromium, args=CHROMIUM_ARGS)
            page = b.new_page(viewport={"width": 1500, "height": 1000})
            page.set_default_timeout(60_000)
            page.goto(info["app"])
            page.get_by_role("combobox", name="trial").click()
            page.get_by_role("option", name=re.compile(re.escape(tid))).click()
            page.get_by_text(re.compile(r"version: v\d+")).wait_for()
            time.sleep(1.0)
            for close in page.locator(".mantine-Notification-closeButton").all():
                close.click()  # the "software WebGL" notice of headless chromium
            time.sleep(1.0)
            page.screenshot(path=str(out / "app.png"))
            viewer = b.new_page(viewport={"width": 1500, "height": 900})
            viewer.goto(info["rerun"])
            time.sleep(15.0)  # the wasm viewer has no "ready" signal in the DOM
            viewer.screenshot(path=str(out / "rerun.png"))
            b.close()
    finally:
        srv.stop()
    print(
        f"wrote {out / 'app.png'} and {out / 'rerun.png'} (trial {tid}); command: "
        f"python -m oidviz.app.screenshot --dataset {args.dataset} --out {args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
