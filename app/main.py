"""`stylemotion-app [PROJECT]`: the authoring window.

``--screenshot OUT.png PROJECT`` opens the project, generates (waiting for the worker
and the first preview frame), renders the window offscreen to a PNG and exits — for
tests and for documentation screenshots.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def _headless_defaults(screenshot: bool) -> None:
    # MuJoCo picks its GL back-end when first imported: choose before anything does.
    from stylemotion.sim.gl import ensure_gl_backend
    ensure_gl_backend()
    if screenshot and "QT_QPA_PLATFORM" not in os.environ and not os.environ.get("DISPLAY") \
            and not os.environ.get("WAYLAND_DISPLAY"):
        os.environ["QT_QPA_PLATFORM"] = "offscreen"


def screenshot(window, path: Path, timeout_s: float = 600.0) -> bool:
    """Wait for the generation and its preview frame, then save the window as PNG."""
    from PySide6.QtCore import QCoreApplication

    ok = window.wait_generated(timeout_s) and window.wait_plots()
    for _ in range(5):
        QCoreApplication.processEvents()
    path.parent.mkdir(parents=True, exist_ok=True)
    if not window.grab().save(str(path)):
        raise OSError(f"could not write {path}")
    return ok


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="stylemotion-app",
                                     description="Stylemotion: the authoring window")
    parser.add_argument("project", nargs="?", type=Path,
                        help="a project (.smproj) or a capture (.bvh, .c3d) to start from")
    parser.add_argument("--screenshot", type=Path, metavar="OUT.png",
                        help="generate, render the window to PNG and exit")
    parser.add_argument("--size", default="1400x900", help="window size (default 1400x900)")
    args = parser.parse_args(argv)
    _headless_defaults(args.screenshot is not None)

    from PySide6.QtWidgets import QApplication

    from app.window import MainWindow

    app = QApplication.instance() or QApplication(sys.argv[:1])
    app.setOrganizationName("Stylemotion")
    app.setApplicationName("stylemotion-app")
    headless = args.screenshot is not None
    window = MainWindow(args.project, interactive=not headless)
    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        parser.error(f"--size must look like 1400x900, not {args.size}")
    window.resize(width, height)
    window.show()
    if headless:
        if args.project is None:
            parser.error("--screenshot needs a PROJECT")
        ok = screenshot(window, args.screenshot)
        failed = window.errors
        window.document.undo_stack.setClean()
        window.close()
        if failed or not ok:
            print(f"stylemotion-app: screenshot written, but "
                  f"{failed[-1] if failed else 'the generation did not finish'}",
                  file=sys.stderr)
            return 2
        print(args.screenshot)
        return 0
    return app.exec()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
