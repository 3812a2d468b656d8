"""`stylemotion-app [PROJECT]`: the authoring window.

Until the full authoring app lands (issue 9) this opens a main window showing the
project's name and what it contains, read through the core library.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _describe(project_path: Path | None) -> tuple[str, str]:
    if project_path is None:
        return "Stylemotion", "No project open. Open a project (*.smproj) to start."
    try:
        data = json.loads(project_path.read_text())
    except (OSError, ValueError) as error:
        return "Stylemotion", f"Could not open {project_path}: {error}"
    name = data.get("name") or project_path.stem
    capture = data.get("capture", "(no capture)")
    robot = data.get("robot", "talos")
    return name, (f"Project '{name}'\nCapture: {capture}\nRobot: {robot}\n\n"
                  "The timeline and robot preview arrive with the authoring-app issue.")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="stylemotion-app")
    parser.add_argument("project", nargs="?", type=Path)
    parser.add_argument("--screenshot", type=Path, help="render the window to PNG and exit")
    args = parser.parse_args(argv)

    from PySide6.QtCore import Qt
    from PySide6.QtWidgets import QApplication, QLabel, QMainWindow

    app = QApplication.instance() or QApplication(sys.argv[:1])
    title, message = _describe(args.project)
    window = QMainWindow()
    window.setWindowTitle(f"Stylemotion — {title}")
    label = QLabel(message)
    label.setAlignment(Qt.AlignCenter)
    window.setCentralWidget(label)
    window.resize(900, 600)
    window.show()
    if args.screenshot:
        app.processEvents()
        window.grab().save(str(args.screenshot))
        return 0
    return app.exec()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
