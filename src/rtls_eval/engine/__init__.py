"""Engines: one driver (plan -> reduce -> finish -> fit), two reductions.

- :mod:`~rtls_eval.engine.plan` — the manifest resolved once: ground truth, configurations,
  delta routing, per-chunk preparation and alignment;
- :mod:`~rtls_eval.engine.memory` — keep every sample (exact);
- :mod:`~rtls_eval.engine.dask` — mergeable summaries on a Dask cluster (optional extra);
- :mod:`~rtls_eval.engine.fit` — statistics, Gamma fit, intervals, comparison, Table 6;
- :mod:`~rtls_eval.engine.evaluate` — :func:`evaluate`, the driver;
- :mod:`~rtls_eval.engine.ingest` — the Parquet store writer; :mod:`~rtls_eval.engine.cameras`
  — per-camera accuracy and Algorithm 1.
"""

from rtls_eval.engine.cameras import evaluate_cameras
from rtls_eval.engine.evaluate import Engine, EngineName, evaluate, get_engine
from rtls_eval.engine.fit import BootstrapMethod, config_rng, fit_configuration, safety_from
from rtls_eval.engine.memory import MemoryEngine, SampleErrors, read_source
from rtls_eval.engine.plan import Plan, make_plan, route_of

__all__ = [
    "BootstrapMethod",
    "Engine",
    "EngineName",
    "MemoryEngine",
    "Plan",
    "SampleErrors",
    "config_rng",
    "evaluate",
    "evaluate_cameras",
    "fit_configuration",
    "get_engine",
    "make_plan",
    "read_source",
    "route_of",
    "safety_from",
]
