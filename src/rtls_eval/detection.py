"""Multi-person detection evaluation (CLEAR-MOD), as for multi-camera people detectors.

A detector reports unlabelled positions per frame; the ground truth has several people per
frame. Per frame, detections are assigned to people by the gated optimal assignment of
:mod:`rtls_eval.association` (gate ``gate_m``); then

- TP: matched pairs (their distances are the errors everything downstream models);
- FP: detections left unmatched; FN: people left unmatched; N_gt: people;
- precision = TP / (TP + FP), recall = TP / N_gt;
- MODA = 1 - (FN + FP) / N_gt; MODP = sum(1 - d / gate_m) / TP;
- identity switches (CLEAR-MOT IDSW) when the detections carry track ids.

Frames are identified by their time rounded to :data:`FRAME_RESOLUTION_S`. A frame only in
the detections counts all its detections as FP, a frame only in the truth all its people as
FN; the counts of such frames are reported separately.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment

from rtls_eval.association import BEYOND_GATE
from rtls_eval.exceptions import InputError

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
        When the detections carry track ids: how often a person's matched track id changes
        from one matched frame to the next (CLEAR-MOT IDSW); None without track ids.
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

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (NaN as None)."""
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in asdict(self).items()}

    def __add__(self, o: DetectionCounts) -> DetectionCounts:
        """Merge the counts of two disjoint sets of frames (same gate)."""
        if o.gate_m != self.gate_m:
            raise ValueError("cannot merge counts of different gates")
        sum_modp = self.modp * self.tp if self.tp else 0.0
        sum_modp += o.modp * o.tp if o.tp else 0.0
        sw = (None if self.id_switches is None or o.id_switches is None
              else self.id_switches + o.id_switches)
        return counts(self.tp + o.tp, self.fp + o.fp, self.fn + o.fn, self.n_gt + o.n_gt,
                      self.n_det + o.n_det, sum_modp, self.gate_m, self.frames + o.frames,
                      self.frames_truth_only + o.frames_truth_only,
                      self.frames_detections_only + o.frames_detections_only, sw)


def counts(tp: int, fp: int, fn: int, n_gt: int, n_det: int, sum_overlap: float,
           gate_m: float, frames: int, truth_only: int, det_only: int,
           id_switches: int | None = None) -> DetectionCounts:
    """:class:`DetectionCounts` from the sums (``sum_overlap`` = sum of 1 - d / gate_m)."""
    nan = math.nan
    return DetectionCounts(
        tp=tp, fp=fp, fn=fn, n_gt=n_gt, n_det=n_det,
        precision=tp / (tp + fp) if tp + fp else nan, recall=tp / n_gt if n_gt else nan,
        moda=1.0 - (fn + fp) / n_gt if n_gt else nan,
        modp=sum_overlap / tp if tp else nan, gate_m=gate_m, frames=frames,
        frames_truth_only=truth_only, frames_detections_only=det_only,
        id_switches=id_switches)


def frame_keys(t: np.ndarray) -> np.ndarray:
    """Integer frame keys of times ``t`` [s] (rounded to :data:`FRAME_RESOLUTION_S`)."""
    return np.rint(np.asarray(t, dtype="float64") / FRAME_RESOLUTION_S).astype(np.int64)


def check_truth(truth: pd.DataFrame, *, path: str | None = None) -> None:
    """Refuse a truth with one person twice in a frame.

    Raises
    ------
    InputError
        Naming the frame time and the id.
    """
    key = pd.DataFrame({"f": frame_keys(truth["t_s"].to_numpy()),
                        "id": truth["id"].astype(str).to_numpy()})
    dup = key.duplicated()
    if bool(dup.any()):
        i = int(np.flatnonzero(dup.to_numpy())[0])
        raise InputError(f"person {key['id'].iloc[i]!r} appears twice in the frame at "
                         f"t = {float(truth['t_s'].iloc[i]):.3f} s; a truth frame lists each "
                         "person once", path=path, field="id")


#: Candidate pairs generated at once (memory bound of the vectorised gating).
PAIRS_PER_BLOCK = 2_000_000


def _assign(dxy: np.ndarray, txy: np.ndarray, d_lo: np.ndarray, d_hi: np.ndarray,
            t_lo: np.ndarray, t_hi: np.ndarray, gate: float) -> tuple[np.ndarray, np.ndarray]:
    """Matched (detection, person) row pairs of every frame: the gated optimal assignment.

    The pairs within the gate are found for many frames at once (vectorised). A pair whose
    detection and person have no other candidate is in every optimal assignment and is
    taken as it is; so is the nearest pair of a star (a detection whose candidates have no
    other candidate, or the reverse). Only what is left, chains of competing candidates,
    goes to the assignment solver, gated as :func:`rtls_eval.association.match` gates.
    """
    nd, ng = d_hi - d_lo, t_hi - t_lo
    work = np.flatnonzero((nd > 0) & (ng > 0))
    out_d: list[np.ndarray] = []
    out_t: list[np.ndarray] = []
    cost = np.cumsum(nd[work] * ng[work])
    start = 0
    while start < work.size:
        stop = int(np.searchsorted(cost, (cost[start - 1] if start else 0) + PAIRS_PER_BLOCK,
                                   "right"))
        stop = max(stop, start + 1)
        fr = work[start:stop]
        # every detection row of these frames, with its frame's people
        ndf = nd[fr]
        di = np.repeat(d_lo[fr], ndf) + (np.arange(ndf.sum()) - np.repeat(np.cumsum(ndf) - ndf,
                                                                         ndf))
        per = np.repeat(ng[fr], nd[fr])              # people per detection row
        first = np.repeat(t_lo[fr], nd[fr])          # first person row per detection row
        pd_ = np.repeat(di, per)
        offs = np.arange(per.sum()) - np.repeat(np.cumsum(per) - per, per)
        pt = np.repeat(first, per) + offs
        dist = np.hypot(dxy[pd_, 0] - txy[pt, 0], dxy[pd_, 1] - txy[pt, 1])
        ok = dist <= gate
        pd_, pt = pd_[ok], pt[ok]
        deg_d = np.bincount(pd_, minlength=len(dxy))
        deg_t = np.bincount(pt, minlength=len(txy))
        lone = (deg_d[pd_] == 1) & (deg_t[pt] == 1)
        out_d.append(pd_[lone])
        out_t.append(pt[lone])
        dist = dist[ok]
        # stars: one detection whose every candidate person has no other candidate (or the
        # reverse) matches its nearest candidate, in every optimal assignment
        star = np.zeros(pd_.size, dtype=bool)
        for centre, leaf, deg_c, deg_l in ((pd_, pt, deg_d, deg_t), (pt, pd_, deg_t, deg_d)):
            cand = ~lone & ~star & (deg_c[centre] > 1) & (deg_l[leaf] == 1)
            full = np.bincount(centre[cand], minlength=deg_c.size) == deg_c
            sel = np.flatnonzero(cand & full[centre])
            if sel.size:
                sel = sel[np.lexsort((dist[sel], centre[sel]))]
                first = sel[np.unique(centre[sel], return_index=True)[1]]
                out_d.append(pd_[first])
                out_t.append(pt[first])
                star[sel] = True
        rest = ~lone & ~star
        if bool(rest.any()):
            rest_d, rest_t = pd_[rest], pt[rest]
            key = np.searchsorted(d_hi, rest_d, "right")  # frame of each contested pair
            order = np.argsort(key, kind="stable")
            key, rest_d, rest_t = key[order], rest_d[order], rest_t[order]
            cuts = np.flatnonzero(np.diff(key)) + 1
            rest_c = dist[rest][order]
            for rd, rt, rc in zip(np.split(rest_d, cuts), np.split(rest_t, cuts),
                                  np.split(rest_c, cuts), strict=True):
                # the contested pairs of one frame as a small dense gated cost matrix
                ud, iu = np.unique(rd, return_inverse=True)
                ut, it = np.unique(rt, return_inverse=True)
                c = np.full((ud.size, ut.size), BEYOND_GATE)
                c[iu, it] = rc
                r, k = linear_sum_assignment(c)
                good = c[r, k] < BEYOND_GATE
                out_d.append(ud[r[good]])
                out_t.append(ut[k[good]])
        start = stop
    if not out_d:
        return np.empty(0, np.int64), np.empty(0, np.int64)
    return np.concatenate(out_d), np.concatenate(out_t)


def id_switches(det: pd.DataFrame, rows: np.ndarray, gt_ids: np.ndarray,
                frame: np.ndarray) -> int | None:
    """CLEAR-MOT identity switches of matched pairs (detection ``rows``, their people
    ``gt_ids`` and frame keys): per person in time order, the changes of the matched track
    id. None when the detections carry no track ids (one label for all)."""
    if "id" not in det.columns or det["id"].nunique() < 2:
        return None
    track = det["id"].astype(str).to_numpy()[rows]
    order = np.lexsort((frame, gt_ids))
    g, tr = gt_ids[order], track[order]
    same_person = g[1:] == g[:-1]
    return int(np.count_nonzero(same_person & (tr[1:] != tr[:-1])))


def evaluate_detections(det: pd.DataFrame, truth: pd.DataFrame, gate_m: float
                        ) -> tuple[pd.DataFrame, DetectionCounts]:
    """Match detections to ground-truth people frame by frame (see the module notes).

    Parameters
    ----------
    det
        Detections: ``t_s``, ``x_m``, ``y_m`` (other columns are kept on the matched rows).
    truth
        People: ``t_s``, ``id``, ``x_m``, ``y_m``.
    gate_m
        Largest distance of a match [m] (> 0).

    Returns
    -------
    (DataFrame, DetectionCounts)
        The matched detections with ``id_gt``, ``x_gt_m``, ``y_gt_m`` (in time order), and
        the counts.

    Raises
    ------
    InputError
        A gate that is not positive, or a person twice in one truth frame.
    """
    if not gate_m > 0 or not math.isfinite(gate_m):
        raise InputError(f"gate_m must be a positive length [m], got {gate_m!r}",
                         field="gate_m")
    check_truth(truth)
    fd = frame_keys(det["t_s"].to_numpy())
    ft = frame_keys(truth["t_s"].to_numpy())
    od = np.argsort(fd, kind="stable")
    ot = np.argsort(ft, kind="stable")
    fd_s, ft_s = fd[od], ft[ot]
    dxy = det[["x_m", "y_m"]].to_numpy(dtype="float64")[od]
    txy = truth[["x_m", "y_m"]].to_numpy(dtype="float64")[ot]
    frames = np.union1d(fd_s, ft_s)
    d_lo = np.searchsorted(fd_s, frames, "left")
    d_hi = np.searchsorted(fd_s, frames, "right")
    t_lo = np.searchsorted(ft_s, frames, "left")
    t_hi = np.searchsorted(ft_s, frames, "right")
    md, mt = _assign(dxy, txy, d_lo, d_hi, t_lo, t_hi, gate_m)
    dist = np.hypot(dxy[md, 0] - txy[mt, 0], dxy[md, 1] - txy[mt, 1])
    tp = int(md.size)
    n_det, n_gt = len(det), len(truth)
    c = counts(tp, n_det - tp, n_gt - tp, n_gt, n_det, float(np.sum(1.0 - dist / gate_m)),
               float(gate_m), int(frames.size),
               int(np.count_nonzero((d_lo == d_hi) & (t_lo < t_hi))),
               int(np.count_nonzero((t_lo == t_hi) & (d_lo < d_hi))))
    rows = od[md]
    ids = truth["id"].astype(str).to_numpy()[ot][mt]
    c = dataclasses.replace(c, id_switches=id_switches(det, rows, ids, fd[rows]))
    out = det.iloc[rows].reset_index(drop=True)
    out["id_gt"] = pd.Categorical(ids)
    out["x_gt_m"] = txy[mt, 0]
    out["y_gt_m"] = txy[mt, 1]
    order = np.argsort(out["t_s"].to_numpy(), kind="stable")
    return out.iloc[order].reset_index(drop=True), c
