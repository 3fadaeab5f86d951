"""Closed-loop campaigns: thousands of C closed loops on Dask (spec, worker, run, summary)."""

from .run import plan, replay, run_campaign
from .spec import load_spec

__all__ = ["load_spec", "plan", "replay", "run_campaign"]
