"""The Dask engine: ``rtls_eval.evaluate(store_manifest, engine="dask")``.

The same plan as the in-memory engine (:mod:`rtls_eval.engine.plan`), on a Parquet store
(:mod:`rtls_eval.io.store`) read with ``dask.dataframe``, one partition per Parquet part:

- every partition is prepared (:func:`~rtls_eval.engine.steps.prepare_source`: clock
  offset, camera fusion) and aligned where it is
  (:func:`~rtls_eval.engine.steps.align_configuration`) — static windows and routes are
  small and travel with the task; samples need no neighbours for either. A mobile CV–UWB
  delta interpolates ``a`` at the times of a partition of ``b`` from the rows of ``a`` in
  that partition's time span widened on both sides (read with a Parquet filter), and
  classifies gaps against ``a``'s global span, so no sample loses its neighbours at a
  partition boundary; a static delta merges per-point position sums;
- each partition returns an :class:`~rtls_eval.models.summary.ErrorSummary` (exact sums
  and a sparse 1 µm histogram, overall and per GT point), merged by a tree reduction, and
  the client wraps it as :class:`~rtls_eval.engine.summary.SummaryErrors`;
- the fit (:mod:`rtls_eval.engine.fit`) is the in-memory engine's code on that protocol.
  The time series of a configuration comes to the client (16 bytes a sample) up to
  ``series_limit`` samples, for the time-batch intervals of walks and the integrated
  autocorrelation time; above, there is no such interval and the configuration's notes
  say so.

Not kept: the per-sample rows (no errors files; the figures draw from the histograms and a
sample of positions). Memory per worker is one partition and its summary.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any
from urllib.parse import urlsplit

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from rtls_eval.align import OK, resample_positions
from rtls_eval.detection import (
    FRAME_RESOLUTION_S,
    PARTS_REASON,
    TRACKING_METRICS,
    frame_keys,
    merge_frames,
)
from rtls_eval.detection import counts as detection_counts
from rtls_eval.engine.base import Reduction
from rtls_eval.engine.plan import ConfigurationPlan, DeltaPlan, Plan, SourcePlan
from rtls_eval.engine.sample_errors import SampleErrors
from rtls_eval.engine.steps import (
    add_counts,
    align_configuration,
    align_detection,
    as_categories,
    pick_id,
    prepare_source,
)
from rtls_eval.engine.summary import SummaryErrors
from rtls_eval.exceptions import InputError, RtlsEvalError, quote
from rtls_eval.io.store import source_parts, store_meta
from rtls_eval.metrics import (
    error_vectors,
    merge_position_sums,
    point_position_sums,
    static_delta_from_sums,
)
from rtls_eval.models.summary import DEFAULT_WIDTH_M, ErrorSummary, summarize
from rtls_eval.results import ErrorsHook
from rtls_eval.schema import Progress, no_progress

#: Positions kept per partition for the scatter figures (every sample is in the statistics).
SAMPLE_PER_PART = 2000
#: Largest configuration whose error series comes to the client [samples].
SERIES_LIMIT = 50_000_000
#: What this engine never keeps (a note of every configuration it reduces).
NOT_KEPT = ("Dask engine: no per-sample errors file and no per-id statistics (the samples "
            "stay on the workers); order statistics and figures from the 1 µm histograms and "
            "a sample of positions")


#: How long a connection to a Dask scheduler may take [s].
CONNECT_TIMEOUT_S = 10.0

#: glibc's mmap threshold [bytes] in the workers of :func:`local_cluster`. distributed's
#: nanny starts each worker with ``MALLOC_TRIM_THRESHOLD_=65536``, which also fixes glibc's
#: mmap threshold at its 128 KiB default: every column of a partition is then a fresh
#: mapping whose pages the kernel faults in again for each partition. Columns below this
#: size come from the heap and are reused (the trim setting stays dask's). On the 2-core
#: benchmark machine the 10^8-sample fit on 2 workers took 28.8-32.2 s without and
#: 17.0-17.3 s with it, workers' peak 0.89-0.99 GB (benchmarks/README.md).
WORKER_MMAP_THRESHOLD = 64 * 1024 * 1024
#: Schemes of Dask scheduler addresses.
SCHEDULER_SCHEMES = ("tcp", "tls", "ucx", "inproc", "ws", "wss")


def scheduler_address(text: str) -> str:
    """A Dask scheduler address ``tcp://HOST:PORT`` (``HOST:PORT`` gets ``tcp://``).

    Raises
    ------
    InputError
        Not an address: another scheme, no host, or no port number.
    """
    addr = text if "://" in text else f"tcp://{text}"
    u = urlsplit(addr)
    try:
        port = u.port
    except ValueError:
        port = None
    if u.scheme not in SCHEDULER_SCHEMES or not u.hostname or port is None or u.path:
        raise InputError(f"scheduler {quote(text)} is not an address like "
                         "tcp://HOST:8786", field="scheduler")
    return addr


@dataclass(frozen=True)
class _Task:
    """What a partition task needs of one configuration (pickled to the workers)."""

    cfg: ConfigurationPlan
    src: SourcePlan
    width_m: float
    series_limit: int
    #: False when the source holds more than ``series_limit`` rows: no partition ships its
    #: series (the merge would drop them anyway); True also for the rare configuration
    #: that selects few enough of a larger source, in a second pass
    ship_series: bool = True


# ---------------------------------------------------------------- partition work (workers)


def _read_part(path: str) -> pd.DataFrame:
    """One file of a store as a frame. pyarrow directly: dask.dataframe's reader costs
    about six times as much per file here (0.31 against 0.05 s for 10^6 rows), and the
    partition columns it adds (source, day) are not used."""
    return pq.read_table(path).to_pandas()


def _align_part(df: pd.DataFrame, task: _Task) -> tuple[pd.DataFrame, dict[str, int]]:
    df = as_categories(df.reset_index(drop=True))
    df, left, _ = prepare_source(df, task.src)
    aligned, excl = align_configuration(df, task.cfg, task.src)
    return aligned, add_counts(excl, left)


def _summary(df: pd.DataFrame, excl: dict[str, int], task: _Task) -> ErrorSummary:
    """The summary of one partition's errors frame, a sample of its positions and (up to
    the limit) its series."""
    k = np.linspace(0, len(df) - 1, min(len(df), SAMPLE_PER_PART)).astype(np.int64)
    vec = error_vectors(df)
    assert vec is not None
    out = summarize(df["error_m"].to_numpy(), df["point"].array, dx=vec[0], dy=vec[1],
                    px=df["x_m"].to_numpy(), py=df["y_m"].to_numpy(),
                    t=df["t_s"].to_numpy(), width=task.width_m, floor=task.cfg.min_error_m,
                    excluded=excl)
    out = replace(out, sample=df[["t_s", "x_m", "y_m"]].iloc[k].reset_index(drop=True))
    return _with_series(out, df["t_s"].to_numpy(), df["error_m"].to_numpy(),
                        task.series_limit, ship=task.ship_series)


def _config_part(df: pd.DataFrame, task: _Task) -> ErrorSummary:
    return _summary(*_align_part(df, task), task)


def _detection_part(df: pd.DataFrame, task: _Task) -> tuple[ErrorSummary, Any, np.ndarray]:
    """A detection configuration on one partition: its frames against the truth's same
    frames (the truth's frames without any detection are counted on the client)."""
    df = as_categories(df.reset_index(drop=True))
    df, left, _ = prepare_source(df, task.src)
    truth = task.cfg.trajectory
    assert truth is not None
    frames = np.unique(frame_keys(df["t_s"].to_numpy()))
    mine = truth[np.isin(frame_keys(truth["t_s"].to_numpy()), frames)]
    aligned, excl, counts = align_detection(df, dataclasses.replace(task.cfg,
                                                                    trajectory=mine),
                                            task.src)
    return _summary(aligned, add_counts(excl, left), task), counts, frames


def _merge_detection(*parts: tuple[ErrorSummary, Any, np.ndarray]
                     ) -> tuple[ErrorSummary, Any, np.ndarray]:
    counts = parts[0][1]
    for p in parts[1:]:
        counts = counts + p[1]
    return (ErrorSummary.merge(*(p[0] for p in parts)), counts,
            np.concatenate([p[2] for p in parts]))


def _detection_total(cfg: ConfigurationPlan, parts: Any, path: Any) -> Any:
    """The counts of a detection configuration from its partitions' counts: the truth's
    frames without a detection are misses, counted once here.

    Raises
    ------
    InputError
        One frame's detections in two partitions (several input files of one day holding
        the same frames): its people would be matched twice.
    """
    _, c, frames = parts
    if np.unique(frames).size != frames.size:
        raise InputError(f"detection configuration {quote(cfg.name)}: the detections of one "
                         "frame are in several Parquet parts; the Dask engine needs each "
                         "frame in one part (ingest one file per time span)", path=path,
                         field=cfg.name)
    truth = cfg.trajectory
    assert truth is not None
    keys = frame_keys(truth["t_s"].to_numpy())
    alone = ~np.isin(keys, frames)
    extra_fn = int(alone.sum())
    k, n = np.unique(keys[alone], return_counts=True)
    missed = pd.DataFrame({"t_s": k * FRAME_RESOLUTION_S, "n_gt": n, "n_det": 0, "tp": 0,
                           "fp": 0, "fn": n})

    def total(c: Any) -> Any:
        per = None if c.per_frame is None else merge_frames(c.per_frame, missed)
        out = detection_counts(c.tp, c.fp, c.fn + extra_fn, c.n_gt + extra_fn, c.n_det,
                               (c.modp * c.tp) if c.tp else 0.0, c.gate_m,
                               c.frames + int(k.size), c.frames_truth_only + int(k.size),
                               c.frames_detections_only, c.id_switches, per)
        missing = dict(c.not_computable)
        if c.tracking is not None:  # partitions apart, truth-only frames added here
            missing.update({m: PARTS_REASON for m in ("id_switches", *TRACKING_METRICS)})
        return replace(out, not_computable=tuple(missing.items()), tracking=None,
                       id_switches=None, other_gates=tuple(total(g) for g in c.other_gates))

    return total(c)


def _with_series(s: ErrorSummary, t: np.ndarray, e: np.ndarray, limit: int, *,
                 ship: bool = True) -> ErrorSummary:
    if not limit:
        return s
    keep = ship and e.size <= limit
    return replace(s, series=(t, e) if keep else None, series_limit=limit)


def _position_sums_part(df: pd.DataFrame, task: _Task, want: str | None, delta: DeltaPlan,
                        side: str) -> dict[str, np.ndarray]:
    aligned, _ = _align_part(df, task)  # exclusions belong to the configuration
    one = pick_id(aligned, want, delta.name, side)
    return point_position_sums(delta.a_side(one) if side == "a" else one)


def _mobile_delta_part(b_df: pd.DataFrame, a_parts: Sequence[str], ta: _Task, tb: _Task,
                       de: DeltaPlan, a_span: tuple[float, float], width_m: float,
                       series_limit: int) -> ErrorSummary:
    """The mobile delta at the samples of one partition of b."""
    b, _ = _align_part(b_df, tb)
    if b.empty:
        return summarize(np.empty(0), None, width=width_m)
    lo, hi = float(b["t_s"].min()), float(b["t_s"].max())
    pad = max(10.0, 2 * de.max_gap_s)
    off = ta.src.offset_s
    flt = [("t_s", ">=", lo - pad - off), ("t_s", "<=", hi + pad + off)]
    a_raw = pd.concat([pq.read_table(p, filters=flt).to_pandas() for p in a_parts],
                      ignore_index=True).sort_values("t_s", kind="stable")
    a, _ = _align_part(a_raw, ta)
    a = de.a_side(pick_id(a, de.a_id, de.name, "a"))
    b = pick_id(b, de.b_id, de.name, "b")
    t = b["t_s"].to_numpy()
    if len(a):
        xy, code = resample_positions(a, t, de.max_gap_s)
    else:
        xy, code = np.full((t.size, 2), np.nan), np.ones(t.size, dtype=np.int8)
    # outside a's local rows but inside its global span: a gap, as in memory
    code = np.where((code == 1) & (t >= a_span[0]) & (t <= a_span[1]), 2, code)
    ok = code == OK
    d = np.hypot(xy[ok, 0] - b["x_m"].to_numpy()[ok], xy[ok, 1] - b["y_m"].to_numpy()[ok])
    excl: dict[str, int] = {}
    for reason, c in (("outside_a", 1), ("a_gap", 2)):
        n = int((code == c).sum())
        if n:
            excl[reason] = n
    out = summarize(d, b["point"].to_numpy()[ok], t=t[ok], width=width_m,
                    floor=de.min_error_m, excluded=excl)
    return _with_series(out, t[ok], d, series_limit)


#: Partition results merged by one task: a tree of fan-in 8 merges 124 partitions in 19
#: tasks instead of 123 pairwise ones, and a k-way histogram merge costs about what a
#: pairwise one did (benchmarks/README.md).
MERGE_FAN_IN = 8


def _tree(items: list[Any], op: Any, fan_in: int = MERGE_FAN_IN) -> Any:
    """A tree of ``op(*group)`` tasks over ``items``, groups of up to ``fan_in`` in order
    (``op`` takes any number of arguments and is associative)."""
    from dask import delayed  # dask: an optional extra

    if not items:
        return delayed(lambda: None)()
    while len(items) > 1:
        items = [delayed(op)(*items[i:i + fan_in]) if i + 1 < len(items) else items[i]
                 for i in range(0, len(items), fan_in)]
    return items[0]


# ---------------------------------------------------------------- the engine (client)


def local_cluster(workers: int) -> Any:
    """The engine's ``distributed.LocalCluster``: ``workers`` single-threaded worker
    processes on 127.0.0.1 (HTTP endpoints on a free loopback port, no dashboard), each
    started with glibc's mmap threshold at :data:`WORKER_MMAP_THRESHOLD` bytes.

    A ``MALLOC_MMAP_THRESHOLD_`` in this process's environment or in dask's
    ``distributed.nanny.pre-spawn-environ`` is the user's and is kept.
    """
    import dask
    from distributed import LocalCluster

    key = "distributed.nanny.pre-spawn-environ"
    env = dict(dask.config.get(key, default={}) or {})
    if "MALLOC_MMAP_THRESHOLD_" not in env and "MALLOC_MMAP_THRESHOLD_" not in os.environ:
        env["MALLOC_MMAP_THRESHOLD_"] = WORKER_MMAP_THRESHOLD
    with dask.config.set({key: env}):
        # no dashboard; the scheduler's HTTP endpoints (health, metrics) on a free
        # loopback port, not on 8787, which another cluster may hold
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                            host="127.0.0.1", dashboard_address=None,
                            scheduler_kwargs={"dashboard": False,
                                              "dashboard_address": "127.0.0.1:0"})


class DaskEngine:
    """Reduce a plan on a Dask cluster (see the module notes).

    Parameters
    ----------
    scheduler
        Address of an existing Dask scheduler (``tcp://HOST:8786``); None starts a
        ``LocalCluster`` of ``workers`` processes on 127.0.0.1.
    workers
        Workers of the local cluster.
    client
        An existing ``distributed.Client`` (takes precedence).
    width_m
        Histogram bin width [m] (percentiles within it; GOF bound in
        :func:`rtls_eval.models.summary.gof_error_bound`).
    series_limit
        A configuration of at most this many samples brings its series to the client.

    Raises
    ------
    RtlsEvalError
        dask or distributed is not installed.
    """

    name = "dask"

    def __init__(self, *, scheduler: str | None = None, workers: int = 2, client: Any = None,
                 width_m: float = DEFAULT_WIDTH_M, series_limit: int = SERIES_LIMIT) -> None:
        try:
            import dask  # noqa: F401
            import distributed  # noqa: F401
        except ImportError as exc:
            raise RtlsEvalError(f"the Dask engine needs dask and distributed ({exc}): "
                                "pip install 'rtls-eval[dask]'") from None
        if workers < 1:
            raise InputError(f"workers must be >= 1, got {workers}", field="workers")
        self.scheduler = scheduler_address(scheduler) if scheduler else None
        self.workers, self.client = workers, client
        self.width_m, self.series_limit = width_m, series_limit

    def _connect(self) -> tuple[Any, Any]:
        from distributed import Client  # distributed: an optional extra

        if self.client is not None:
            return self.client, None
        if self.scheduler:
            addr = self.scheduler
            quiet = logging.getLogger("distributed")
            level = quiet.level
            quiet.setLevel(logging.CRITICAL)  # a failed connect logs dozens of retries
            try:
                c = Client(addr, timeout=CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError, ValueError) as exc:
                raise RtlsEvalError(f"cannot reach the Dask scheduler at {addr} within "
                                    f"{CONNECT_TIMEOUT_S:g} s ({type(exc).__name__})") from None
            finally:
                quiet.setLevel(level)
            return c, c
        cluster = local_cluster(self.workers)
        return Client(cluster), cluster

    def reduce(self, plan: Plan, *, keep_series: bool = True,
               progress: Progress = no_progress, on_errors: ErrorsHook | None = None
               ) -> Reduction:
        """Align and summarise every configuration and delta of a store campaign.

        ``on_errors`` is accepted for the engine interface and never called: this engine
        keeps no per-sample rows.

        Raises
        ------
        InputError
            A source is not a store (``format = "store"``).
        """
        from dask import delayed  # dask: an optional extra

        camp = plan.campaign
        bad = [n for n, s in camp.sources.items() if s.format != "store"]
        if bad:
            raise InputError(f"the Dask engine reads a Parquet store; source(s) "
                             f"{', '.join(bad)} are not: run rtls-eval ingest CAMPAIGN --store "
                             "DIR and fit DIR/campaign.toml", path=camp.path,
                             field=f"sources.{bad[0]}.format")
        limit = self.series_limit if keep_series else 0
        parts = {n: [str(p) for p in source_parts(s.path)] for n, s in camp.sources.items()}
        metas = {n: store_meta(s.path) for n, s in camp.sources.items()}  # footers only
        tasks = {c.name: _Task(c, plan.sources[c.source], self.width_m, limit,
                               ship_series=metas[c.source].rows <= limit)
                 for c in plan.configurations}

        def partitions(source: str) -> list[Any]:
            return [delayed(_read_part)(p) for p in parts[source]]

        def once(value: Any) -> Any:
            """``value`` as one key of the graph, which every partition's task depends
            on: a static configuration's windows (0.9 MB for 33,000 of them) and a
            delta's list of parts go to each worker once, not into each of the (10^3)
            tasks (about 1 GB of task messages at 10^9 samples)."""
            return delayed(value, pure=True, traverse=False)

        client, own = self._connect()
        try:
            progress("computing on the Dask cluster")

            def compute(graphs: dict[str, Any]) -> dict[str, Any]:
                keys = list(graphs)
                futures = client.compute([graphs[k] for k in keys])
                return dict(zip(keys, client.gather(futures), strict=True))

            def configurations(todo: dict[str, _Task]) -> dict[str, Any]:
                graphs = {}
                for n, t in todo.items():
                    shared = once(t)
                    graphs[n] = _tree([delayed(_config_part if t.cfg.one_target
                                               else _detection_part)(p, shared)
                                       for p in partitions(t.cfg.source)],
                                      ErrorSummary.merge if t.cfg.one_target
                                      else _merge_detection)
                return compute(graphs)

            summaries = configurations(tasks)
            # a configuration with few enough samples of a source too large to ship series
            # for: its series in a second pass (as if it had been shipped at once)
            again = {n: replace(t, ship_series=True) for n, t in tasks.items()
                     if not t.ship_series and t.cfg.one_target
                     and summaries[n].total.n <= limit}
            if again:
                summaries.update(configurations(again))
            graphs: dict[str, Any] = {}
            for de in plan.deltas:
                ta, tb = tasks[de.a], tasks[de.b]
                shared_de = once(de)
                if de.scenario == "static":
                    for side, t, want in (("a", ta, de.a_id), ("b", tb, de.b_id)):
                        shared = once(t)
                        graphs[f"{de.name}\0{side}"] = _tree(
                            [delayed(_position_sums_part)(p, shared, want, shared_de, side)
                             for p in partitions(t.cfg.source)], merge_position_sums)
                else:
                    a_tot = summaries[de.a].total
                    a_parts, sa, sb = once(parts[ta.cfg.source]), once(ta), once(tb)
                    graphs[de.name] = _tree(
                        [delayed(_mobile_delta_part)(p, a_parts, sa, sb, shared_de,
                                                     (a_tot.tmin, a_tot.tmax), self.width_m,
                                                     limit)
                         for p in partitions(tb.cfg.source)], ErrorSummary.merge)
            summaries.update(compute(graphs) if graphs else {})
        finally:
            if own is not None:
                own.close()
                if own is not client:
                    client.close()

        progress("building the results")
        order = [str(p) for p in plan.points["point"]]
        errors: dict[str, Any] = {}
        excluded: dict[str, dict[str, int]] = {}
        notes: list[str] = []
        detection: dict[str, Any] = {}
        for c in plan.configurations:
            s = summaries[c.name]
            if not c.one_target:  # a detection configuration: its counts too
                detection[c.name] = _detection_total(c, s, camp.path)
                s = s[0]
            errors[c.name] = SummaryErrors(s, c.min_error_m, order, note=self._note(s),
                                           name=f"errors of {c.name!r}")
            excluded[c.name] = {**metas[c.source].skipped, **s.excluded}
        for de in plan.deltas:
            if de.scenario == "static":
                df, excl = static_delta_from_sums(summaries[f"{de.name}\0a"] or {},
                                                  summaries[f"{de.name}\0b"] or {})
                errors[de.name] = SampleErrors(df, "delta_m", de.min_error_m,
                                               name=f"errors of {de.name!r}")
            else:
                s = summaries[de.name]
                excl = dict(s.excluded)
                errors[de.name] = SummaryErrors(s, de.min_error_m, order, note=self._note(s),
                                                name=f"errors of {de.name!r}")
            excluded[de.name] = excl
        return Reduction(errors, excluded, metas, tuple(notes), detection=detection)

    def _note(self, s: ErrorSummary) -> str:
        if s.series is None and s.series_limit:
            return (f"{NOT_KEPT}; the time series ({s.total.n:,} samples) is over "
                    f"series_limit = {s.series_limit:,}, so there is no time-batch interval")
        return NOT_KEPT
