"""Tracking metrics of people detections with track ids: CLEAR-MOT, identity and HOTA.

The detections of a multi-camera people tracker carry track ids; the ground truth names
its people. Per frame the two are matched within ``gate_m`` (Euclidean distance on the
floor), and three families of metrics follow, each as its reference tool defines it:

- **CLEAR-MOT** (Bernardin and Stiefelhagen 2008, as py-motmetrics computes it): a person
  matched to a track in an earlier frame keeps that track while it is within the gate; the
  rest are assigned optimally (the most pairs, then the smallest total distance). A person
  matched to another track than before is an identity switch (IDSW). MOTA = 1 - (FN + FP +
  IDSW) / N_gt; MOTP is the mean distance of the matches [m]. MT / PT / ML count the people
  tracked in at least 80 %, 20-80 %, less than 20 % of their frames; a fragmentation is a
  run of misses between a person's first and last tracked frame.
- **Identity** (Ristani et al. 2016): people and tracks are matched once for the whole
  sequence, maximising the frames in which a matched pair is within the gate (IDTP);
  IDF1 = 2 IDTP / (N_gt + N_det), IDP = IDTP / N_det, IDR = IDTP / N_gt.
- **HOTA** (Luiten et al. 2021, as TrackEval computes it) with the similarity
  ``S = max(0, 1 - d / gate_m)``: at each localisation threshold alpha of
  :data:`HOTA_ALPHAS`, per frame the assignment maximising global-alignment-weighted
  similarity, the matches with S >= alpha; DetA = TP / (TP + FN + FP), AssA the mean over
  the matches of their pair's association IoU, HOTA = sqrt(DetA AssA), LocA the mean S of
  the matches; the reported HOTA, DetA, AssA are the means over the alphas.

Several sequences (``pool``) are combined by each family's own rule: CLEAR-MOT and
identity counts are summed (identity matches stay per sequence), HOTA's TP / FN / FP are
summed and AssA, AssRe, AssPr and LocA are averaged weighted by each sequence's TP.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from rtls_eval.assignment import linear_sum_assignment

#: HOTA's localisation thresholds (TrackEval's ``np.arange(0.05, 0.99, 0.05)``).
HOTA_ALPHAS: np.ndarray = np.arange(0.05, 0.99, 0.05)
#: A person tracked in at least this share of their frames is mostly tracked ...
MOSTLY_TRACKED = 0.8
#: ... and in less than this share mostly lost.
MOSTLY_LOST = 0.2
_EPS = float(np.finfo(float).eps)


@dataclass(frozen=True)
class TrackingMetrics:
    """Tracking metrics of one sequence (or of several, pooled; see the module notes).

    Attributes
    ----------
    gate_m
        The matching gate [m].
    n_gt, n_det, people, tracks
        Ground-truth detections and tracker detections; distinct people and track ids.
    mota, motp_m, tp, fp, fn, id_switches, fragmentations
        CLEAR-MOT (``tp`` includes the switches' matches; ``motp_m`` [m]).
    mostly_tracked, partially_tracked, mostly_lost
        People by the share of their frames they were tracked in.
    idf1, idp, idr, idtp, idfp, idfn
        Identity metrics.
    hota, deta, assa, loca, detre, detpr, assre, asspr
        HOTA and its parts (means over :data:`HOTA_ALPHAS`).
    hota_per_alpha
        HOTA at each alpha of :data:`HOTA_ALPHAS`.
    """

    gate_m: float
    n_gt: int
    n_det: int
    people: int
    tracks: int
    mota: float
    motp_m: float
    tp: int
    fp: int
    fn: int
    id_switches: int
    fragmentations: int
    mostly_tracked: int
    partially_tracked: int
    mostly_lost: int
    idf1: float
    idp: float
    idr: float
    idtp: int
    idfp: int
    idfn: int
    hota: float
    deta: float
    assa: float
    loca: float
    detre: float
    detpr: float
    assre: float
    asspr: float
    hota_per_alpha: tuple[float, ...]
    # per-alpha sums, for pooling sequences (not in to_dict)
    _hota_tp: tuple[float, ...] = field(default=(), repr=False)
    _hota_fn: tuple[float, ...] = field(default=(), repr=False)
    _hota_fp: tuple[float, ...] = field(default=(), repr=False)
    _assa: tuple[float, ...] = field(default=(), repr=False)
    _assre: tuple[float, ...] = field(default=(), repr=False)
    _asspr: tuple[float, ...] = field(default=(), repr=False)
    _loca: tuple[float, ...] = field(default=(), repr=False)
    _dist_sum_m: float = field(default=0.0, repr=False)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (NaN as None; without the pooling sums)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            if f.name.startswith("_"):
                continue
            v = getattr(self, f.name)
            if isinstance(v, tuple):
                out[f.name] = [None if not math.isfinite(x) else x for x in v]
            else:
                out[f.name] = None if isinstance(v, float) and not math.isfinite(v) else v
        return out

    def __add__(self, o: TrackingMetrics) -> TrackingMetrics:
        """Pool two sequences (same gate) by each family's rule (module notes)."""
        if o.gate_m != self.gate_m:
            raise ValueError("cannot pool tracking metrics of different gates")

        def add(a: tuple[float, ...], b: tuple[float, ...]) -> np.ndarray:
            return np.asarray(a) + np.asarray(b)

        tp = add(self._hota_tp, o._hota_tp)
        return _finish(
            gate_m=self.gate_m, n_gt=self.n_gt + o.n_gt, n_det=self.n_det + o.n_det,
            people=self.people + o.people, tracks=self.tracks + o.tracks,
            tp=self.tp + o.tp, fp=self.fp + o.fp, fn=self.fn + o.fn,
            switches=self.id_switches + o.id_switches,
            frag=self.fragmentations + o.fragmentations,
            mt=self.mostly_tracked + o.mostly_tracked,
            pt=self.partially_tracked + o.partially_tracked,
            ml=self.mostly_lost + o.mostly_lost, dist_sum=self._dist_sum_m + o._dist_sum_m,
            idtp=self.idtp + o.idtp, hota_tp=tp, hota_fn=add(self._hota_fn, o._hota_fn),
            hota_fp=add(self._hota_fp, o._hota_fp),
            assa_sum=add(self._assa, o._assa), assre_sum=add(self._assre, o._assre),
            asspr_sum=add(self._asspr, o._asspr), loca_sum=add(self._loca, o._loca))


def _div(a: float, b: float) -> float:
    return a / b if b else math.nan


def _finish(*, gate_m: float, n_gt: int, n_det: int, people: int, tracks: int, tp: int,
            fp: int, fn: int, switches: int, frag: int, mt: int, pt: int, ml: int,
            dist_sum: float, idtp: int, hota_tp: np.ndarray, hota_fn: np.ndarray,
            hota_fp: np.ndarray, assa_sum: np.ndarray, assre_sum: np.ndarray,
            asspr_sum: np.ndarray, loca_sum: np.ndarray) -> TrackingMetrics:
    """The metrics from their sums (``*_sum``: the per-alpha AssA, AssRe, AssPr times TP
    and LocA's similarity sum, which pool by addition)."""
    tp_a = np.maximum(1.0, hota_tp)
    assa = assa_sum / tp_a
    assre = assre_sum / tp_a
    asspr = asspr_sum / tp_a
    loca = np.maximum(1e-10, loca_sum) / np.maximum(1e-10, hota_tp)
    detre = hota_tp / np.maximum(1.0, hota_tp + hota_fn)
    detpr = hota_tp / np.maximum(1.0, hota_tp + hota_fp)
    deta = hota_tp / np.maximum(1.0, hota_tp + hota_fn + hota_fp)
    hota = np.sqrt(deta * assa)
    idfn, idfp = n_gt - idtp, n_det - idtp
    return TrackingMetrics(
        gate_m=gate_m, n_gt=n_gt, n_det=n_det, people=people, tracks=tracks,
        mota=1.0 - (fn + fp + switches) / n_gt if n_gt else math.nan,
        motp_m=_div(dist_sum, tp), tp=tp, fp=fp, fn=fn, id_switches=switches,
        fragmentations=frag, mostly_tracked=mt, partially_tracked=pt, mostly_lost=ml,
        idf1=_div(2 * idtp, n_gt + n_det), idp=_div(idtp, n_det), idr=_div(idtp, n_gt),
        idtp=idtp, idfp=idfp, idfn=idfn,
        hota=float(hota.mean()), deta=float(deta.mean()), assa=float(assa.mean()),
        loca=float(loca.mean()), detre=float(detre.mean()), detpr=float(detpr.mean()),
        assre=float(assre.mean()), asspr=float(asspr.mean()),
        hota_per_alpha=tuple(float(x) for x in hota),
        _hota_tp=tuple(map(float, hota_tp)), _hota_fn=tuple(map(float, hota_fn)),
        _hota_fp=tuple(map(float, hota_fp)), _assa=tuple(map(float, assa_sum)),
        _assre=tuple(map(float, assre_sum)), _asspr=tuple(map(float, asspr_sum)),
        _loca=tuple(map(float, loca_sum)), _dist_sum_m=float(dist_sum))


def _gated_pairs(g_frame: np.ndarray, d_frame: np.ndarray, gxy: np.ndarray, dxy: np.ndarray,
                 gate_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every (ground-truth row, detection row, distance) of one frame within ``gate_m``,
    in frame order (then ground-truth row, then detection row).

    Up to :data:`ALL_PAIRS_MAX` same-frame pairs, every one of them is measured
    (:func:`_same_frame_pairs`); beyond, one k-d tree over all frames at once: each frame
    is moved along x by its index times more than the floor's extent plus the gate, so
    only rows of one frame can be within the gate of each other, and the distances are
    then recomputed from the positions. Both give the same pairs and distances (tested):
    the first spares a small evaluation scipy.spatial's import (0.3 s)."""
    empty = (np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0))
    if not g_frame.size or not d_frame.size:
        return empty
    pairs_all = _same_frame_pairs(g_frame, d_frame)
    if pairs_all is not None:
        gi, di = pairs_all
    else:
        gi, di = _tree_pairs(g_frame, d_frame, gxy, dxy, gate_m)
    dist = np.hypot(gxy[gi, 0] - dxy[di, 0], gxy[gi, 1] - dxy[di, 1])
    keep = dist <= gate_m
    gi, di, dist = gi[keep], di[keep], dist[keep]
    order = np.lexsort((di, gi, g_frame[gi]))
    return gi[order], di[order], dist[order]


#: Most same-frame (ground truth, detection) pairs :func:`_gated_pairs` measures one by
#: one (about 40 MB of temporaries); more go through a k-d tree.
ALL_PAIRS_MAX = 1_000_000


def _same_frame_pairs(g_frame: np.ndarray, d_frame: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray] | None:
    """Every (ground-truth row, detection row) of one frame, or None when they are more
    than :data:`ALL_PAIRS_MAX`."""
    og = np.argsort(g_frame, kind="stable")
    od = np.argsort(d_frame, kind="stable")
    gs, ds = g_frame[og], d_frame[od]
    # each ground-truth row's frame's detections: [lo, hi) of the sorted detections
    lo = np.searchsorted(ds, gs, side="left")
    hi = np.searchsorted(ds, gs, side="right")
    count = hi - lo
    total = int(count.sum())
    if total > ALL_PAIRS_MAX:
        return None
    gi = np.repeat(og, count)
    first = np.cumsum(count) - count  # each ground-truth row's first pair
    offset = np.arange(total) - np.repeat(first, count)
    di = od[np.repeat(lo, count) + offset]
    return gi.astype(np.int64, copy=False), di.astype(np.int64, copy=False)


def _tree_pairs(g_frame: np.ndarray, d_frame: np.ndarray, gxy: np.ndarray, dxy: np.ndarray,
                gate_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The same-frame (ground-truth row, detection row) pairs a k-d tree finds within a
    little more than ``gate_m`` (see :func:`_gated_pairs`). A row whose position is not
    finite is within no gate (as in the pairs measured one by one), so it is left out of
    the trees."""
    from scipy.spatial import cKDTree

    g_rows = np.flatnonzero(np.isfinite(gxy).all(axis=1))
    d_rows = np.flatnonzero(np.isfinite(dxy).all(axis=1))
    if not g_rows.size or not d_rows.size:
        return np.empty(0, np.int64), np.empty(0, np.int64)
    _, inv = np.unique(np.r_[g_frame[g_rows], d_frame[d_rows]], return_inverse=True)
    both = np.r_[gxy[g_rows], dxy[d_rows]]
    lo = both.min(axis=0)
    span = float(both[:, 0].max() - lo[0]) + 4.0 * gate_m + 1.0
    shifted = both - lo
    shifted[:, 0] += inv * span
    n_g = g_rows.size
    tree_d = cKDTree(shifted[n_g:])
    tree_g = cKDTree(shifted[:n_g])
    pairs = tree_g.sparse_distance_matrix(tree_d, gate_m * (1 + 1e-9) + 1e-9,
                                          output_type="ndarray")
    gi = g_rows[pairs["i"]].astype(np.int64)
    di = d_rows[pairs["j"]].astype(np.int64)
    same = g_frame[gi] == d_frame[di]
    return gi[same], di[same]


def tracking_metrics(gt_frame: Any, gt_id: Any, gt_xy: Any, det_frame: Any, det_id: Any,
                     det_xy: Any, gate_m: float, *, hota: bool = True) -> TrackingMetrics:
    """Tracking metrics of one sequence (see the module notes).

    Parameters
    ----------
    gt_frame, det_frame
        Integer frame keys of each ground-truth and each detection row (equal keys: one
        frame).
    gt_id, det_id
        Integer codes of the person of each ground-truth row and of the track of each
        detection (a track at most once per frame).
    gt_xy, det_xy
        (n, 2) positions [m].
    gate_m
        Largest distance of a match [m] (> 0).
    hota
        Also compute HOTA (False: its fields are NaN; for timing CLEAR-MOT and identity
        alone against tools that compute only those).

    Returns
    -------
    TrackingMetrics

    Notes
    -----
    The gated pairs of all frames are collected at once. A frame whose gated pairs are
    disjoint (each person near at most one detection and each detection near at most one
    person, the usual case) has one matching under every rule, so it is settled with array
    operations; only the others go through the per-frame assignments.
    """
    gf = np.asarray(gt_frame, dtype=np.int64)
    df = np.asarray(det_frame, dtype=np.int64)
    people, go = np.unique(np.asarray(gt_id, dtype=np.int64), return_inverse=True)
    tracks, dh = np.unique(np.asarray(det_id, dtype=np.int64), return_inverse=True)
    gxy = np.asarray(gt_xy, dtype=float).reshape(-1, 2)
    dxy = np.asarray(det_xy, dtype=float).reshape(-1, 2)
    n_o, n_h = people.size, tracks.size
    n_gt, n_det = gf.size, df.size
    pg, pd_, pdist = _gated_pairs(gf, df, gxy, dxy, gate_m)
    pf = gf[pg]  # the frame of each pair (pairs are in frame order)
    # frames whose gated pairs are disjoint
    g_deg = np.bincount(pg, minlength=n_gt)
    d_deg = np.bincount(pd_, minlength=n_det)
    shared = (g_deg[pg] > 1) | (d_deg[pd_] > 1)
    complex_frames = np.unique(pf[shared])
    # ---- CLEAR-MOT, frame by frame in time order
    frames = np.union1d(gf, df)
    fi_pair = np.searchsorted(frames, pf)
    p_cut = np.searchsorted(fi_pair, np.arange(frames.size + 1))
    last = np.full(n_o, -1, dtype=np.int64)
    matched_g = np.zeros(n_gt, dtype=bool)
    mot_g: list[np.ndarray] = []
    mot_d: list[np.ndarray] = []
    mot_dist: list[np.ndarray] = []
    switches = 0

    def settle(mg: np.ndarray, md: np.ndarray, mdist: np.ndarray, one_frame: bool) -> None:
        """Matches in time order: count the switches against each person's previous
        track and keep the latest (``one_frame``: each person once)."""
        nonlocal switches
        o, h = go[mg], dh[md]
        if one_frame:
            prev = last[o]
            switches += int(np.count_nonzero((prev >= 0) & (prev != h)))
            last[o] = h
        else:
            by = np.argsort(o, kind="stable")
            ob, hb = o[by], h[by]
            change = np.empty(ob.size, dtype=bool)
            change[0] = True
            np.not_equal(ob[1:], ob[:-1], out=change[1:])
            prev = last[ob]
            prev[1:] = np.where(change[1:], prev[1:], hb[:-1])
            switches += int(np.count_nonzero((prev >= 0) & (prev != hb)))
            final = np.empty(ob.size, dtype=bool)
            final[-1] = True
            final[:-1] = change[1:]
            last[ob[final]] = hb[final]
        mot_g.append(mg)
        mot_d.append(md)
        mot_dist.append(mdist)

    hard = np.searchsorted(frames, complex_frames)  # frame indices, ascending
    start = 0
    for f in (*hard.tolist(), frames.size):  # runs of disjoint frames, then a shared one
        a, b = p_cut[start], p_cut[f]
        if b > a:  # disjoint pairs: all of them match
            settle(pg[a:b], pd_[a:b], pdist[a:b], one_frame=False)
        if f < frames.size:
            a, b = p_cut[f], p_cut[f + 1]
            settle(*_clear_mot_frame(pg[a:b], pd_[a:b], pdist[a:b], go, dh, last),
                   one_frame=True)
        start = f + 1
    mg_all = np.concatenate(mot_g) if mot_g else np.empty(0, np.int64)
    dist_all = np.concatenate(mot_dist) if mot_dist else np.empty(0)
    matched_g[mg_all] = True
    tp = int(mg_all.size)
    fp, fn = n_det - tp, n_gt - tp
    # MT / PT / ML and fragmentations, per person over their frames in time order
    by_person = np.lexsort((gf, go))
    p_sorted, t_sorted = go[by_person], matched_g[by_person]
    share = np.bincount(go, weights=matched_g, minlength=n_o) / np.maximum(
        np.bincount(go, minlength=n_o), 1)
    present = np.bincount(go, minlength=n_o) > 0
    mt = int(np.count_nonzero(present & (share >= MOSTLY_TRACKED)))
    ml = int(np.count_nonzero(present & (share < MOSTLY_LOST)))
    pt = int(np.count_nonzero(present)) - mt - ml
    same = p_sorted[1:] == p_sorted[:-1]
    # a fragmentation: a tracked frame followed by a missed one, with a tracked frame of
    # the same person later
    drop = same & t_sorted[:-1] & ~t_sorted[1:]
    later = np.zeros(p_sorted.size, dtype=bool)  # a tracked frame at or after each row
    rev = t_sorted[::-1].astype(np.int64)
    seg = p_sorted[::-1]
    csum = np.cumsum(rev)
    start_of = np.r_[0, np.flatnonzero(seg[1:] != seg[:-1]) + 1]
    base = np.repeat(np.r_[0, csum[start_of[1:] - 1]], np.diff(np.r_[start_of, seg.size]))
    later[::-1] = (csum - base) > 0
    frag = int(np.count_nonzero(drop & later[1:]))
    # ---- identity: one global assignment of people to tracks
    pair_count = np.bincount(go[pg] * n_h + dh[pd_], minlength=n_o * n_h).reshape(n_o, n_h)
    r, c = linear_sum_assignment(-pair_count) if pair_count.size else (np.empty(0, int),
                                                                        np.empty(0, int))
    idtp = int(pair_count[r, c].sum())
    # ---- HOTA (TrackEval's algorithm); pairs at the gate have similarity 0
    n_a = HOTA_ALPHAS.size
    if not hota:
        nan = np.full(n_a, np.nan)
        return _finish(gate_m=float(gate_m), n_gt=int(n_gt), n_det=int(n_det),
                       people=int(n_o), tracks=int(n_h), tp=tp, fp=fp, fn=fn,
                       switches=switches, frag=frag, mt=mt, pt=pt, ml=ml,
                       dist_sum=float(dist_all.sum()), idtp=idtp, hota_tp=nan, hota_fn=nan,
                       hota_fp=nan, assa_sum=nan, assre_sum=nan, asspr_sum=nan,
                       loca_sum=nan)
    pos = pdist < gate_m
    sg, sd, sim = pg[pos], pd_[pos], 1.0 - pdist[pos] / gate_m
    row_sum = np.bincount(sg, weights=sim, minlength=n_gt)
    col_sum = np.bincount(sd, weights=sim, minlength=n_det)
    iou = sim / (row_sum[sg] + col_sum[sd] - sim)
    potential = np.bincount(go[sg] * n_h + dh[sd], weights=iou,
                            minlength=n_o * n_h).reshape(n_o, n_h)
    o_count = np.bincount(go, minlength=n_o).astype(float)
    h_count = np.bincount(dh, minlength=n_h).astype(float)
    glob = potential / np.maximum(o_count[:, None] + h_count[None, :] - potential, _EPS)
    sgd = np.bincount(sg, minlength=n_gt)
    sdd = np.bincount(sd, minlength=n_det)
    s_shared = (sgd[sg] > 1) | (sdd[sd] > 1)
    s_frame = gf[sg]
    tangled = np.isin(s_frame, np.unique(s_frame[s_shared]))
    hm_g, hm_d, hm_s = [sg[~tangled]], [sd[~tangled]], [sim[~tangled]]
    if tangled.any():
        hf = s_frame[tangled]
        cut = np.flatnonzero(np.r_[True, hf[1:] != hf[:-1], True])
        hg, hd, hs = sg[tangled], sd[tangled], sim[tangled]
        for k in range(cut.size - 1):
            lo, hi = cut[k], cut[k + 1]
            rows, ri = _compact(hg[lo:hi])
            cols, ci = _compact(hd[lo:hi])
            sm = np.zeros((rows.size, cols.size))
            sm[ri, ci] = hs[lo:hi]
            score = glob[np.ix_(go[rows], dh[cols])] * sm
            mr, mc = linear_sum_assignment(-score)
            ok = sm[mr, mc] > 0
            hm_g.append(rows[mr[ok]])
            hm_d.append(cols[mc[ok]])
            hm_s.append(sm[mr, mc][ok])
    m_g, m_d, m_s = np.concatenate(hm_g), np.concatenate(hm_d), np.concatenate(hm_s)
    hota_tp = np.zeros(n_a)
    loca_sum = np.zeros(n_a)
    assa_sum = np.zeros(n_a)
    assre_sum = np.zeros(n_a)
    asspr_sum = np.zeros(n_a)
    pair_key = go[m_g] * n_h + dh[m_d]
    for k, alpha in enumerate(HOTA_ALPHAS):
        sel = m_s >= alpha - _EPS
        hota_tp[k] = np.count_nonzero(sel)
        loca_sum[k] = m_s[sel].sum()
        counts = np.bincount(pair_key[sel], minlength=n_o * n_h).reshape(n_o, n_h)
        if not counts.any():
            continue
        nz_o, nz_h = np.nonzero(counts)
        mcount = counts[nz_o, nz_h].astype(float)
        union = o_count[nz_o] + h_count[nz_h] - mcount
        assa_sum[k] = float(np.sum(mcount * mcount / np.maximum(1.0, union)))
        assre_sum[k] = float(np.sum(mcount * mcount / np.maximum(1.0, o_count[nz_o])))
        asspr_sum[k] = float(np.sum(mcount * mcount / np.maximum(1.0, h_count[nz_h])))
    return _finish(gate_m=float(gate_m), n_gt=int(n_gt), n_det=int(n_det), people=int(n_o),
                   tracks=int(n_h), tp=tp, fp=fp, fn=fn, switches=switches, frag=frag,
                   mt=mt, pt=pt, ml=ml, dist_sum=float(dist_all.sum()), idtp=idtp,
                   hota_tp=hota_tp, hota_fn=n_gt - hota_tp, hota_fp=n_det - hota_tp,
                   assa_sum=assa_sum, assre_sum=assre_sum, asspr_sum=asspr_sum,
                   loca_sum=loca_sum)


def _clear_mot_frame(pg: np.ndarray, pd_: np.ndarray, dist: np.ndarray, go: np.ndarray,
                     dh: np.ndarray, last: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The CLEAR-MOT matches of one frame from its gated pairs: a person whose track of
    the latest match is within the gate keeps it (in the order of the ground-truth rows,
    the first such person of a track, as py-motmetrics); the rest are assigned by
    :func:`_assign`. Returns the matched ground-truth rows, detection rows, distances."""
    new_row = np.empty(pg.size, dtype=bool)  # pg is sorted: its rows without a sort
    new_row[0] = True
    np.not_equal(pg[1:], pg[:-1], out=new_row[1:])
    ri = np.cumsum(new_row) - 1
    rows = pg[new_row]
    cols, ci = _compact(pd_)
    # carry forward: the pairs whose detection is the person's previous track
    keep = last[go[pg]] == dh[pd_]
    kr, kc = ri[keep], ci[keep]
    if kc.size > 1:  # a track kept by its first person only (one track per row already)
        _, first = np.unique(kc, return_index=True)
        kr, kc = kr[first], kc[first]
    g_m = np.full(rows.size, -1, dtype=np.int64)
    g_m[kr] = kc
    taken = np.zeros(cols.size, dtype=bool)
    taken[kc] = True
    cost = np.full((rows.size, cols.size), np.inf)
    cost[ri, ci] = dist
    free_g = np.flatnonzero(g_m < 0)
    free_d = np.flatnonzero(~taken)
    if free_g.size and free_d.size:
        pick, _ = _assign(cost[np.ix_(free_g, free_d)])
        g_m[free_g[pick >= 0]] = free_d[pick[pick >= 0]]
    hit = np.flatnonzero(g_m >= 0)
    return rows[hit], cols[g_m[hit]], cost[hit, g_m[hit]]


def _compact(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(values, return_inverse=True)`` for the row numbers of one frame: by a
    lookup table over their range when it is short (a file in frame order), else sorted."""
    lo, hi = int(values.min()), int(values.max())
    if hi - lo > 4 * values.size + 64:
        return np.unique(values, return_inverse=True)
    present = np.zeros(hi - lo + 1, dtype=bool)
    present[values - lo] = True
    rank = np.cumsum(present) - 1
    return np.flatnonzero(present) + lo, rank[values - lo]


def _assign(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows' columns (-1: none) of the assignment with the most finite pairs, then the
    smallest total cost (py-motmetrics' rule for gated pairs)."""
    finite = np.isfinite(cost)
    out = np.full(cost.shape[0], -1, dtype=np.int64)
    if not finite.any():
        return out, np.empty(0)
    big = float(np.abs(cost[finite]).sum()) + 1.0
    rows, cols = linear_sum_assignment(np.where(finite, cost, big * cost.size))
    ok = finite[rows, cols]
    out[rows[ok]] = cols[ok]
    return out, cost[rows[ok], cols[ok]]
