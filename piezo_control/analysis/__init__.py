"""Offline analysis of recorded runs (piezo-analyze)."""
from .cli import analyze, main
from .core import AnalysisError, compute, load_run, segments

__all__ = ["analyze", "main", "AnalysisError", "compute", "load_run", "segments"]
