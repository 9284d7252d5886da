"""The named choices of options (enums) and the defaults the command line shows.

This module imports nothing beyond the standard library, so ``rtls-eval --help`` and the
help of every command are built without loading the scientific stack. Each enum is
re-exported by the module that acts on it (e.g. :class:`EngineName` by
:mod:`rtls_eval.engine`).
"""

from __future__ import annotations

import enum


class EngineName(enum.StrEnum):
    """The engines :func:`rtls_eval.engine.evaluate` can run."""

    memory = "memory"
    dask = "dask"


class BootstrapMethod(enum.StrEnum):
    """How the 95% intervals are made (see :mod:`rtls_eval.models.bootstrap`)."""

    block = "block"
    iid = "iid"


class SampleFormat(enum.StrEnum):
    """How :func:`rtls_eval.simulate.simulate_campaign` stores positions."""

    mqtt = "mqtt"        # Pozyx and CV MQTT captures (the bundled sample)
    csv = "csv"
    parquet = "parquet"


class SchemaName(enum.StrEnum):
    """The documents with a JSON Schema (:func:`rtls_eval.output.schemas.json_schema`)."""

    results = "results"
    models = "models"
    campaign = "campaign"


class CaptureKind(enum.StrEnum):
    """What :func:`rtls_eval.output.convert.convert_capture` reads of a capture."""

    auto = "auto"
    pozyx = "pozyx"
    cv = "cv"


class TimeUnit(enum.StrEnum):
    """Time units of input columns (``time_unit``; :data:`rtls_eval.schema.TIME_UNITS`)."""

    s = "s"
    ms = "ms"
    us = "us"
    ns = "ns"


class LengthUnit(enum.StrEnum):
    """Length units of input columns (``length_unit``; :data:`rtls_eval.schema.LENGTH_UNITS`)."""

    m = "m"
    cm = "cm"
    mm = "mm"


#: Default window that groups ranges of one tag into one fix [s] (``format = "ranges"``).
DEFAULT_WINDOW_S = 0.4

#: Environment variable holding the MQTT password (never a command-line argument).
PASSWORD_ENV = "RTLS_EVAL_MQTT_PASSWORD"

__all__ = ["DEFAULT_WINDOW_S", "PASSWORD_ENV", "BootstrapMethod", "CaptureKind", "EngineName",
           "LengthUnit", "SampleFormat", "SchemaName", "TimeUnit"]
