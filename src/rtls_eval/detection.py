"""Multi-person detection evaluation (CLEAR-MOD), as for multi-camera people detectors.

A detector reports unlabelled positions per frame; the ground truth has several people per
frame. Per frame, detections are assigned to people by the gated optimal assignment of
:mod:`rtls_eval.association` (gate ``gate_m``); then

- TP: matched pairs (their distances are the errors everything downstream models);
- FP: detections left unmatched; FN: people left unmatched; N_gt: people;
- precision = TP / (TP + FP), recall = TP / N_gt;
- MODA = 1 - (FN + FP) / N_gt; MODP = sum(1 - d / gate_m) / TP;
- with track ids on the detections (and a truth that names its people) the tracking
  metrics of :mod:`rtls_eval.tracking`: MOTA, IDF1, HOTA and the rest.

Frames are identified by their time rounded to :data:`FRAME_RESOLUTION_S`. A frame only in
the detections counts all its detections as FP, a frame only in the truth all its people as
FN; the counts of such frames are reported separately.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import pandas as pd

from rtls_eval.association import match
from rtls_eval.exceptions import InputError
from rtls_eval.tracking import TrackingMetrics, tracking_metrics
from rtls_eval.validate import usable_rows

#: The tracking metrics reported in :attr:`DetectionCounts.tracking` (and named in
#: ``not_computable`` when missing).
TRACKING_METRICS: tuple[str, ...] = ("mota", "motp_m", "idf1", "idp", "idr", "hota",
                                     "deta", "assa", "loca", "mostly_tracked",
                                     "partially_tracked", "mostly_lost", "fragmentations")
#: Why partitions evaluated apart (the Dask engine) have no tracking metrics.
PARTS_REASON = ("the tracking metrics need each sequence whole (the Dask engine evaluates "
                "partitions apart)")

#: ``id_gt`` of matches to a truth without an id column.
UNNAMED = "(unnamed)"

#: Frames of the detections and of the truth with times equal to this are one frame [s].
FRAME_RESOLUTION_S = 1e-3


@dataclass(frozen=True)
class DetectionCounts:
    """CLEAR-MOD counts of a detection configuration.

    Attributes
    ----------
    tp, fp, fn, n_gt, n_det
        Matched pairs, unmatched detections, missed people, people, detections.
    precision, recall, moda, modp
        As in the module notes (NaN when undefined: no detection, no person, no match).
    gate_m
        The association gate [m].
    frames, frames_truth_only, frames_detections_only
        Frames evaluated; of them, frames with people but no detection, and detections
        but no person.
    id_switches
        When the detections carry track ids: CLEAR-MOT identity switches (as
        ``tracking.id_switches``); None without track ids, or when the truth has no ids.
    not_computable
        (metric, reason) of each metric the inputs cannot give (identity switches and the
        tracking metrics without track ids, or with a truth that does not name its people).
    tracking
        MOTA, IDF1, HOTA and the rest (:class:`rtls_eval.tracking.TrackingMetrics`) when
        the detections carry track ids and the truth names its people; None otherwise.
    other_gates
        The counts (and tracking metrics) at the further gates of a gate list, in order;
        this object is the first gate's, which the errors and models use.
    per_frame
        The counts of each evaluated frame in time order (:data:`FRAME_COLUMNS`), or None;
        not part of :meth:`to_dict` (the writers save it as a file).
    """

    tp: int
    fp: int
    fn: int
    n_gt: int
    n_det: int
    precision: float
    recall: float
    moda: float
    modp: float
    gate_m: float
    frames: int
    frames_truth_only: int
    frames_detections_only: int
    id_switches: int | None = None
    per_frame: pd.DataFrame | None = field(default=None, repr=False, compare=False)
    not_computable: tuple[tuple[str, str], ...] = ()
    tracking: TrackingMetrics | None = None
    other_gates: tuple[DetectionCounts, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (NaN as None; without :attr:`per_frame`; ``not_computable`` as a
        table metric -> reason)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            if f.name == "per_frame":
                continue
            v = getattr(self, f.name)
            if f.name == "not_computable":
                if v:
                    out[f.name] = dict(v)
                continue
            if f.name == "tracking":
                if v is not None:
                    out[f.name] = v.to_dict()
                continue
            if f.name == "other_gates":
                if v:
                    out["gates"] = [dataclasses.replace(g, other_gates=()).to_dict()
                                    for g in (self, *v)]
                continue
            out[f.name] = None if isinstance(v, float) and not math.isfinite(v) else v
        return out

    def __add__(self, o: DetectionCounts) -> DetectionCounts:
        """Merge the counts of two disjoint sets of frames (same gate)."""
        if o.gate_m != self.gate_m:
            raise ValueError("cannot merge counts of different gates")
        sum_modp = self.modp * self.tp if self.tp else 0.0
        sum_modp += o.modp * o.tp if o.tp else 0.0
        sw = (None if self.id_switches is None or o.id_switches is None
              else self.id_switches + o.id_switches)
        per = (None if self.per_frame is None or o.per_frame is None
               else merge_frames(self.per_frame, o.per_frame))
        missing = dict((*self.not_computable, *o.not_computable))
        if self.tracking is not None or o.tracking is not None:
            missing.update(dict.fromkeys(TRACKING_METRICS, PARTS_REASON))
        merged = counts(self.tp + o.tp, self.fp + o.fp, self.fn + o.fn, self.n_gt + o.n_gt,
                        self.n_det + o.n_det, sum_modp, self.gate_m, self.frames + o.frames,
                        self.frames_truth_only + o.frames_truth_only,
                        self.frames_detections_only + o.frames_detections_only, sw, per)
        gates = tuple(a + b for a, b in zip(self.other_gates, o.other_gates, strict=True))
        return dataclasses.replace(merged, not_computable=tuple(missing.items()),
                                   other_gates=gates)

    def pooled(self, o: DetectionCounts) -> DetectionCounts:
        """Two sequences (configurations) as one row: the counts summed and the tracking
        metrics pooled by their own rules (:class:`rtls_eval.tracking.TrackingMetrics`);
        a metric missing in either is missing in the pool."""
        if o.gate_m != self.gate_m or len(o.other_gates) != len(self.other_gates):
            raise ValueError("cannot pool counts of different gates")
        sum_modp = (self.modp * self.tp if self.tp else 0.0) + (o.modp * o.tp if o.tp else 0.0)
        sw = (None if self.id_switches is None or o.id_switches is None
              else self.id_switches + o.id_switches)
        merged = counts(self.tp + o.tp, self.fp + o.fp, self.fn + o.fn, self.n_gt + o.n_gt,
                        self.n_det + o.n_det, sum_modp, self.gate_m, self.frames + o.frames,
                        self.frames_truth_only + o.frames_truth_only,
                        self.frames_detections_only + o.frames_detections_only, sw, None)
        tracking = (None if self.tracking is None or o.tracking is None
                    else self.tracking + o.tracking)
        return dataclasses.replace(
            merged, tracking=tracking,
            not_computable=tuple(dict((*self.not_computable, *o.not_computable)).items()),
            other_gates=tuple(a.pooled(b) for a, b in zip(self.other_gates, o.other_gates,
                                                          strict=True)))


#: Columns of :attr:`DetectionCounts.per_frame`: the frame time [s] and its counts.
FRAME_COLUMNS: tuple[str, ...] = ("t_s", "n_gt", "n_det", "tp", "fp", "fn")


def merge_frames(*parts: pd.DataFrame) -> pd.DataFrame:
    """Per-frame counts of disjoint sets of frames as one series in time order."""
    out = pd.concat(parts, ignore_index=True)
    return out.sort_values("t_s", kind="stable").reset_index(drop=True)


def counts(tp: int, fp: int, fn: int, n_gt: int, n_det: int, sum_overlap: float,
           gate_m: float, frames: int, truth_only: int, det_only: int,
           id_switches: int | None = None, per_frame: pd.DataFrame | None = None
           ) -> DetectionCounts:
    """:class:`DetectionCounts` from the sums (``sum_overlap`` = sum of 1 - d / gate_m)."""
    nan = math.nan
    return DetectionCounts(
        tp=tp, fp=fp, fn=fn, n_gt=n_gt, n_det=n_det,
        precision=tp / (tp + fp) if tp + fp else nan, recall=tp / n_gt if n_gt else nan,
        moda=1.0 - (fn + fp) / n_gt if n_gt else nan,
        modp=sum_overlap / tp if tp else nan, gate_m=gate_m, frames=frames,
        frames_truth_only=truth_only, frames_detections_only=det_only,
        id_switches=id_switches, per_frame=per_frame)


def frame_keys(t: np.ndarray) -> np.ndarray:
    """Integer frame keys of times ``t`` [s] (rounded to :data:`FRAME_RESOLUTION_S`)."""
    return np.rint(np.asarray(t, dtype="float64") / FRAME_RESOLUTION_S).astype(np.int64)


def check_truth(truth: pd.DataFrame, frame: np.ndarray, codes: np.ndarray, *,
                path: str | None = None) -> None:
    """Refuse a truth with one person twice in a frame (``frame``: frame numbers,
    ``codes``: person codes of the rows).

    Raises
    ------
    InputError
        Naming the frame time and the id.
    """
    key = frame.astype(np.int64) * (int(codes.max(initial=0)) + 1) + codes
    order = np.argsort(key, kind="stable")
    dup = np.flatnonzero(key[order][1:] == key[order][:-1])
    if dup.size:
        i = int(order[dup[0] + 1])
        raise InputError(f"person {str(truth['id'].iloc[i])!r} appears twice in the frame at "
                         f"t = {float(truth['t_s'].iloc[i]):.3f} s; a truth frame lists each "
                         "person once", path=path, field="id")


def _distinct(keys: np.ndarray) -> np.ndarray:
    """The distinct values of ``keys`` in order (one pass when they are sorted already, as
    frames of a recording are)."""
    if keys.size and bool(np.all(keys[1:] >= keys[:-1])):
        return keys[np.r_[True, keys[1:] != keys[:-1]]]
    return np.unique(keys)


def candidate_pairs(dxy: np.ndarray, txy: np.ndarray, d_frame: np.ndarray,
                    t_frame: np.ndarray, gate: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every (detection, person) pair of one frame within ``gate`` [m] of each other.

    A sweep along x: people are sorted by (frame, x) as one float key (frames far apart),
    and each detection searches the people within ``gate`` of its own key, so the work is
    the pairs within a strip of width 2 ``gate``, not every pair of a frame.

    Parameters
    ----------
    dxy, txy
        (n, 2) detection and (m, 2) person positions [m].
    d_frame, t_frame
        Their frame numbers (0, 1, ...: integers).
    gate
        Largest distance of a pair [m].

    Returns
    -------
    (numpy.ndarray, numpy.ndarray, numpy.ndarray)
        Detection rows, person rows and their distances [m]. A row whose position is not
        usable (:func:`rtls_eval.validate.usable`: NaN, infinite or out of range) is in no
        pair.
    """
    if not len(dxy) or not len(txy):
        return np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0)
    d_ok = usable_rows(dxy)
    t_ok = usable_rows(txy)
    if not (d_ok.all() and t_ok.all()):
        # a position that breaks the validation rule (NaN, inf, 1e300: a library caller's
        # input, the readers drop them) is near nothing: it pairs with no one, and the
        # sweep key of the others does not depend on it
        d_rows, t_rows = np.flatnonzero(d_ok), np.flatnonzero(t_ok)
        pd_, pt, dist = candidate_pairs(dxy[d_rows], txy[t_rows], d_frame[d_rows],
                                        t_frame[t_rows], gate)
        return d_rows[pd_], t_rows[pt], dist
    x0 = min(float(dxy[:, 0].min()), float(txy[:, 0].min()))
    width = max(float(dxy[:, 0].max()), float(txy[:, 0].max())) - x0 + 4.0 * gate + 1.0
    kt = t_frame * width + (txy[:, 0] - x0)
    kd = d_frame * width + (dxy[:, 0] - x0)
    slack = 4.0 * float(np.spacing(max(float(kt.max()), float(kd.max()), 1.0)))
    order = np.argsort(kt, kind="stable")
    kt = kt[order]
    lo = np.searchsorted(kt, kd - gate - slack, "left")
    n = np.searchsorted(kt, kd + gate + slack, "right") - lo
    pd_ = np.repeat(np.arange(len(dxy)), n)
    pt = order[np.repeat(lo, n) + (np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n))]
    dist = np.hypot(dxy[pd_, 0] - txy[pt, 0], dxy[pd_, 1] - txy[pt, 1])
    ok = (dist <= gate) & (d_frame[pd_] == t_frame[pt])
    return pd_[ok], pt[ok], dist[ok]


def _assign(dxy: np.ndarray, txy: np.ndarray, d_frame: np.ndarray, t_frame: np.ndarray,
            gate: float) -> tuple[np.ndarray, np.ndarray]:
    """Matched (detection, person) row pairs of every frame: the gated optimal assignment.

    The pairs within the gate (:func:`candidate_pairs`) split into connected components
    (scipy.sparse.csgraph); the optimal assignment of a frame is the union of its
    components' optimal assignments, each solved as cheaply as its shape allows:

    - one pair: in every optimal assignment;
    - a star (one detection, several people, or the reverse): its nearest pair;
    - two detections and two people: the better of the two perfect assignments (more
      pairs, then the smaller total distance), in closed form for all such components;
    - anything larger: :func:`rtls_eval.association.match` (the gated
      scipy.optimize.linear_sum_assignment every association of rtls_eval uses) on the
      component.
    """
    pd_, pt, dist = candidate_pairs(dxy, txy, d_frame, t_frame, gate)
    if not pd_.size:
        return pd_, pt
    nd = len(dxy)
    label = component_labels(pd_, nd + pt, nd + len(txy))
    comp = label[pd_]
    n_edge = np.bincount(comp)
    used = np.zeros(label.size, dtype=bool)  # a mask, not np.unique: linear time
    used[pd_] = True
    used[nd + pt] = True
    n_det = np.bincount(label[:nd][used[:nd]], minlength=n_edge.size)
    n_per = np.bincount(label[nd:][used[nd:]], minlength=n_edge.size)
    out_d: list[np.ndarray] = []
    out_t: list[np.ndarray] = []
    # one pair: in every optimal assignment (most components; no sorting)
    lone = (n_edge == 1)[comp]
    out_d.append(pd_[lone])
    out_t.append(pt[lone])
    # stars: the nearest pair of a component with one detection or one person
    star = ((n_det == 1) | (n_per == 1))[comp]
    sel = np.flatnonzero(star & ~lone)
    if sel.size:
        sel = sel[np.lexsort((dist[sel], comp[sel]))]
        first = sel[np.unique(comp[sel], return_index=True)[1]]
        out_d.append(pd_[first])
        out_t.append(pt[first])
    # two by two: cost[c, i, j] of the i-th detection and j-th person of component c
    square = ((n_det == 2) & (n_per == 2))[comp]
    sel = np.flatnonzero(square)
    if sel.size:
        sel = sel[np.lexsort((pt[sel], pd_[sel], comp[sel]))]
        c_, uc = np.unique(comp[sel], return_inverse=True)
        first_d = pd_[sel][np.unique(uc, return_index=True)[1]]
        i = (pd_[sel] != first_d[uc]).astype(np.int64)
        lo_t = np.full(c_.size, np.iinfo(np.int64).max)
        np.minimum.at(lo_t, uc, pt[sel])
        j = (pt[sel] != lo_t[uc]).astype(np.int64)
        cost = np.full((c_.size, 2, 2), np.inf)
        cost[uc, i, j] = dist[sel]
        det_of = np.zeros((c_.size, 2), np.int64)
        per_of = np.zeros((c_.size, 2), np.int64)
        det_of[uc, i] = pd_[sel]
        per_of[uc, j] = pt[sel]
        fin = np.isfinite(cost)
        pairs_a = fin[:, 0, 0].astype(int) + fin[:, 1, 1]
        pairs_b = fin[:, 0, 1].astype(int) + fin[:, 1, 0]
        sum_a = np.where(fin[:, 0, 0], cost[:, 0, 0], 0.0) + np.where(fin[:, 1, 1],
                                                                     cost[:, 1, 1], 0.0)
        sum_b = np.where(fin[:, 0, 1], cost[:, 0, 1], 0.0) + np.where(fin[:, 1, 0],
                                                                     cost[:, 1, 0], 0.0)
        take_b = (pairs_b > pairs_a) | ((pairs_b == pairs_a) & (sum_b < sum_a))
        for k in (0, 1):
            kk = np.where(take_b, 1 - k, k)
            ok = fin[np.arange(c_.size), k, kk]
            out_d.append(det_of[ok, k])
            out_t.append(per_of[np.flatnonzero(ok), kk[ok]])
    rest = np.flatnonzero(~star & ~square)
    if rest.size:
        # each remaining component through the one association code of rtls_eval
        rest = rest[np.argsort(comp[rest], kind="stable")]
        cuts = np.flatnonzero(np.diff(comp[rest])) + 1
        for part in np.split(rest, cuts):
            ud_, ut_ = np.unique(pd_[part]), np.unique(pt[part])
            who, _ = match(dxy[ud_], txy[ut_], gate)
            hit = who >= 0
            out_d.append(ud_[hit])
            out_t.append(ut_[who[hit]])
    return np.concatenate(out_d), np.concatenate(out_t)


def component_labels(u: np.ndarray, v: np.ndarray, n_nodes: int) -> np.ndarray:
    """Connected component of each of ``n_nodes`` nodes of the undirected graph with edges
    (u[k], v[k]): the labels of ``scipy.sparse.csgraph.connected_components`` (components
    numbered in order of their smallest node; tested against it), by vectorised hooking
    to the smaller root and pointer jumping, without importing scipy.sparse (0.25-0.35 s
    of a detection evaluation). Each pass over the edges that are still between two
    trees joins each such tree to another: a few passes for the per-frame graphs of
    detections and people."""
    parent = np.arange(n_nodes, dtype=np.int64)
    u = np.asarray(u, dtype=np.int64)
    v = np.asarray(v, dtype=np.int64)
    while u.size:
        pu, pv = parent[u], parent[v]
        apart = pu != pv
        if not apart.any():
            break
        lo, hi = np.minimum(pu[apart], pv[apart]), np.maximum(pu[apart], pv[apart])
        np.minimum.at(parent, hi, lo)  # hook each root to a smaller one it touches
        while True:  # jump: every node to its root
            grand = parent[parent]
            if np.array_equal(grand, parent):
                break
            parent = grand
        u, v = u[apart], v[apart]  # joined edges stay joined
    return np.unique(parent, return_inverse=True)[1].astype(np.int32)


def evaluate_detections(det: pd.DataFrame, truth: pd.DataFrame,
                        gate_m: float | Sequence[float]
                        ) -> tuple[pd.DataFrame, DetectionCounts]:
    """Match detections to ground-truth people frame by frame (see the module notes).

    Parameters
    ----------
    det
        Detections: ``t_s``, ``x_m``, ``y_m`` (other columns are kept on the matched rows).
    truth
        People: ``t_s``, ``x_m``, ``y_m`` and ``id`` (without it every row is a person of
        its frame, and identity switches are not computable).
    gate_m
        Largest distance of a match [m] (> 0), or several: the first gives the matched
        detections and the counts, the others ``counts.other_gates``.

    Returns
    -------
    (DataFrame, DetectionCounts)
        The matched detections with ``id_gt``, ``x_gt_m``, ``y_gt_m`` (in time order), and
        the counts (with MOTA, IDF1, HOTA in ``counts.tracking`` when the detections carry
        track ids in ``id`` and the truth names its people).

    Examples
    --------
    >>> import pandas as pd, rtls_eval
    >>> truth = pd.DataFrame({"t_s": [0.0, 0.0, 0.1], "id": ["a", "b", "a"],
    ...                       "x_m": [0.0, 5.0, 0.1], "y_m": [0.0, 0.0, 0.0]})
    >>> det = pd.DataFrame({"t_s": [0.0, 0.1, 0.1], "id": ["7", "7", "8"],
    ...                     "x_m": [0.2, 0.1, 9.0], "y_m": [0.0, 0.0, 0.0]})
    >>> _, c = rtls_eval.evaluate_detections(det, truth, [0.5, 1.0])
    >>> c.tp, c.fp, c.fn, round(c.moda, 3), round(c.tracking.mota, 3)
    (2, 1, 1, 0.333, 0.333)

    Raises
    ------
    InputError
        A gate that is not positive, or a person twice in one truth frame.
    """
    gates = [float(g) for g in (gate_m if isinstance(gate_m, Sequence) else [gate_m])]
    if not gates:
        raise InputError("gate_m lists no gate", field="gate_m")
    matched, c, _ = evaluate_frames(det, truth, gates[0])
    if len(gates) > 1:
        c = dataclasses.replace(c, other_gates=tuple(
            dataclasses.replace(evaluate_frames(det, truth, g)[1], per_frame=None)
            for g in gates[1:]))
    return matched, c


def evaluate_frames(det: pd.DataFrame, truth: pd.DataFrame, gate_m: float
                    ) -> tuple[pd.DataFrame, DetectionCounts, pd.DataFrame]:
    """:func:`evaluate_detections` with the per-frame series of the counts.

    Returns
    -------
    (DataFrame, DetectionCounts, DataFrame)
        As :func:`evaluate_detections`, and one row per evaluated frame (in time order):
        ``t_s`` (the frame time, [s]), ``n_gt``, ``n_det``, ``tp``, ``fp``, ``fn``.
    """
    if not gate_m > 0 or not math.isfinite(gate_m):
        raise InputError(f"gate_m must be a positive length [m], got {gate_m!r}",
                         field="gate_m")
    fd = frame_keys(det["t_s"].to_numpy())
    ft = frame_keys(truth["t_s"].to_numpy())
    frames = np.union1d(_distinct(fd), _distinct(ft))
    d_frame, t_frame = np.searchsorted(frames, fd), np.searchsorted(frames, ft)
    named = "id" in truth.columns
    if named:
        codes, uniques = pd.factorize(truth["id"])  # hashes the column as it is typed
        codes = np.asarray(codes, dtype=np.int64)
        names = [str(u) for u in uniques]
        check_truth(truth, t_frame, codes)
    else:  # people without names: each truth row is one person in its frame
        codes = np.zeros(len(truth), dtype=np.int64)
        names = [UNNAMED]
    dxy = det[["x_m", "y_m"]].to_numpy(dtype="float64")
    txy = truth[["x_m", "y_m"]].to_numpy(dtype="float64")
    md, mt = _assign(dxy, txy, d_frame, t_frame, gate_m)
    order = np.lexsort((mt, d_frame[md]))  # time order, then person
    md, mt = md[order], mt[order]
    dist = np.hypot(dxy[md, 0] - txy[mt, 0], dxy[md, 1] - txy[mt, 1])
    n_f = frames.size
    per = pd.DataFrame({"t_s": frames * FRAME_RESOLUTION_S,
                        "n_gt": np.bincount(t_frame, minlength=n_f),
                        "n_det": np.bincount(d_frame, minlength=n_f),
                        "tp": np.bincount(d_frame[md], minlength=n_f)})
    per["fp"] = per["n_det"] - per["tp"]
    per["fn"] = per["n_gt"] - per["tp"]
    tp = int(md.size)
    n_det, n_gt = len(det), len(truth)
    c = counts(tp, n_det - tp, n_gt - tp, n_gt, n_det, float(np.sum(1.0 - dist / gate_m)),
               float(gate_m), int(n_f),
               int(np.count_nonzero((per["n_det"] == 0) & (per["n_gt"] > 0))),
               int(np.count_nonzero((per["n_gt"] == 0) & (per["n_det"] > 0))))
    tracked = "id" in det.columns and det["id"].nunique() > 1
    tracking = None
    why = None
    if not named:
        why = "the truth does not name its people (no id column)"
    elif not tracked:
        why = "the detections carry no track ids"
    else:
        track_codes, _ = pd.factorize(det["id"])
        tracking = tracking_metrics(ft, codes, txy, fd, np.asarray(track_codes), dxy,
                                    float(gate_m))
    missing = () if why is None else tuple((m, why) for m in ("id_switches",
                                                              *TRACKING_METRICS))
    c = dataclasses.replace(c, id_switches=None if tracking is None else tracking.id_switches,
                            per_frame=per, not_computable=missing, tracking=tracking)
    out = det.iloc[md].reset_index(drop=True)
    out["id_gt"] = pd.Categorical.from_codes(codes[mt], categories=pd.Index(names,
                                                                           dtype=object))
    out["x_gt_m"] = txy[mt, 0]
    out["y_gt_m"] = txy[mt, 1]
    return out, c, per
