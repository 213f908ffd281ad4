"""Scoring a flight the way the letter scores its own (section V; Tables II-IV, VI).

``doa-daemon evaluate RECORDING [--truth MOCAP.csv]`` replays a ``--record`` recording
through the pipeline (:mod:`.flight`), joins its detections with the truth in time
(:mod:`.truth` documents the truth CSV), computes the letter's metrics (:mod:`.metrics`)
and prints them as Markdown tables like the letter's (:mod:`.report`), with PNG plots
(:mod:`.plots`, matplotlib). :mod:`.campaign` simulates a campaign with known truth and
injected errors; ``doa-daemon export RECORDING --mcap OUT.mcap`` (:mod:`.export`) writes
the flight for Foxglove. The names below load their modules on first use, so that the
command line registers these commands without importing the pipeline.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["EvalOptions", "Evaluation", "Flight", "Truth", "TruthRow", "TruthWriter",
           "evaluate_flight", "read_truth", "replay_flight", "write_truth"]

_HOME = {"EvalOptions": "metrics", "Evaluation": "metrics", "evaluate_flight": "metrics",
         "Flight": "flight", "replay_flight": "flight", "Truth": "truth",
         "TruthRow": "truth", "TruthWriter": "truth", "read_truth": "truth",
         "write_truth": "truth"}


def __getattr__(name: str) -> Any:
    if name in _HOME:
        return getattr(importlib.import_module(f"{__name__}.{_HOME[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
