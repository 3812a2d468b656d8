"""The package's layering: the core never imports Qt."""
import ast
from pathlib import Path

CORE = Path(__file__).resolve().parents[1] / "stylemotion"


def test_core_has_no_qt_import():
    offenders = []
    for source in CORE.rglob("*.py"):
        tree = ast.parse(source.read_text(), filename=str(source))
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                if name.split(".")[0] in {"PySide6", "PyQt5", "PyQt6", "pyqtgraph", "app"}:
                    offenders.append(f"{source.relative_to(CORE.parent)}: {name}")
    assert offenders == []
