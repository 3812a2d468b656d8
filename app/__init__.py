"""The Stylemotion desktop app (PySide6 + pyqtgraph): a view of the core library."""
