"""Engines: one driver (plan -> reduce -> finish -> fit), two reductions.

- :mod:`~rtls_eval.engine.plan` — the manifest resolved once: ground truth, typed
  configurations, delta routing (data only);
- :mod:`~rtls_eval.engine.steps` — the steps, written once: source preparation, a
  configuration's samples in the ground truth's frame, alignment and errors (used by the
  engines, the registration and the per-camera evaluation);
- :mod:`~rtls_eval.engine.base` — the :class:`Engine` protocol and its :class:`Reduction`;
- :mod:`~rtls_eval.engine.memory` — keep every sample (exact; its errors are
  :class:`~rtls_eval.engine.sample_errors.SampleErrors`);
- :mod:`~rtls_eval.engine.dask` — mergeable summaries on a Dask cluster (optional extra);
- :mod:`~rtls_eval.engine.fit` — statistics, Gamma fit, intervals, comparison, Table 6;
- :mod:`~rtls_eval.engine.evaluate` — :func:`evaluate`, the driver;
- :mod:`~rtls_eval.engine.ingest` — the Parquet store writer; :mod:`~rtls_eval.engine.cameras`
  — per-camera accuracy and Algorithm 1.
"""

from rtls_eval.engine.base import Engine, Reduction
from rtls_eval.engine.cameras import evaluate_cameras
from rtls_eval.engine.evaluate import EngineName, evaluate, get_engine
from rtls_eval.engine.fit import (
    BootstrapMethod,
    config_rng,
    fit_configuration,
    fit_model,
    safety_from,
)
from rtls_eval.engine.memory import MemoryEngine, read_source
from rtls_eval.engine.plan import Plan, make_plan, route_of
from rtls_eval.engine.sample_errors import SampleErrors

__all__ = [
    "BootstrapMethod",
    "Engine",
    "EngineName",
    "MemoryEngine",
    "Plan",
    "Reduction",
    "SampleErrors",
    "config_rng",
    "evaluate",
    "evaluate_cameras",
    "fit_configuration",
    "fit_model",
    "get_engine",
    "make_plan",
    "read_source",
    "route_of",
    "safety_from",
]
