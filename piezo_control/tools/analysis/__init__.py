"""Offline analysis of recorded runs (piezo-analyze)."""
from piezo_control.tools.analysis.cli import analyze, main
from piezo_control.tools.analysis.core import AnalysisError, compute, load_run, segments

__all__ = ["analyze", "main", "AnalysisError", "compute", "load_run", "segments"]
