"""``apsim report``: figures and tables from saved CSVs only, never re-simulating; and the
selection of an experiment's arm from its selection evaluations."""

from apsim.report.build import build_report
from apsim.report.selection import select_arm, write_selection

__all__ = ["build_report", "select_arm", "write_selection"]
