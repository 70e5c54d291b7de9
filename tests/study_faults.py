"""Trial functions that fail on purpose, for the study's resume tests.

They live in their own module so that spawned worker processes can import them by name.
"""
from __future__ import annotations

import os

from mfrl.learner.study.runner import StudyConfig, TrialSpec, run_trial

CRASH_KEY = "sf/r_inc=0/1"


def crash_on_key(cfg: StudyConfig, spec: TrialSpec):
    """Kill the worker process (no exception, no cleanup) on one trial: a worker killed mid-study."""
    if spec.key == CRASH_KEY:
        os._exit(17)
    return run_trial(cfg, spec)


def raise_on_key(cfg: StudyConfig, spec: TrialSpec):
    """An ordinary exception in one trial: that trial fails, the others run."""
    if spec.key == CRASH_KEY:
        raise RuntimeError("injected failure")
    return run_trial(cfg, spec)
