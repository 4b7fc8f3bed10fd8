"""Offline thesis tools on the simulated set: closed-loop runs, gain tuning, the Table 3.1 experiment.

The only part of :mod:`actuator_agent` that needs :mod:`sim`.
"""

from actuator_agent._lazy import lazy_exports

_EXPORTS = {
    "ExperimentConfig": "experiment",
    "ExperimentResult": "experiment",
    "run_experiment": "experiment",
    "format_table": "experiment",
    "run_closed_loop": "closed_loop",
    "StepMetrics": "closed_loop",
    "step_metrics": "closed_loop",
    "TuningConfig": "tuning",
    "TuningResult": "tuning",
    "tune_feedback": "tuning",
    "tune_all": "tuning",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
