"""The HTML report: sections of text, tables and figures, written atomically."""
from nanoscan.report.html import Report, Section

__all__ = ["Report", "Section"]
