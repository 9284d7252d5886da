"""Availability of a twin: which slots of the update grid the system reports.

Two causes are kept apart:

- **blind regions**: a camera reports nobody outside its confidence regions (the
  calibration JSON's ``regions``); slots whose ground truth is outside every region are
  not reported and are left out of the next fit;
- **dropouts**: a two-state (on/off) Markov chain over the remaining slots, fitted by
  maximum likelihood from the transitions between consecutive slots of each segment:
  ``p(on -> off) = #(on, off) / #(on, .)`` and ``p(off -> on) = #(off, on) / #(off, .)``.
  Its off runs (gaps) and on runs are geometric with means ``1 / p(off -> on)`` and
  ``1 / p(on -> off)`` slots.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rtls_eval.camera import Region


@dataclass(frozen=True)
class Availability:
    """The on/off chain and the blind regions.

    Attributes
    ----------
    p_on_off, p_off_on
        Transition probabilities per slot.
    slots
        Slots the chain was fitted on (outside blind regions).
    gaps
        Off runs observed [count].
    regions
        Confidence regions; none means no blind region is modelled.
    """

    p_on_off: float
    p_off_on: float
    slots: int = 0
    gaps: int = 0
    regions: tuple[Region, ...] = ()

    @property
    def on_fraction(self) -> float:
        """Long-run fraction of slots reported (outside blind regions)."""
        total = self.p_on_off + self.p_off_on
        return 1.0 if total == 0 else self.p_off_on / total

    @property
    def mean_gap_slots(self) -> float:
        """Mean off run [slots] (inf when the chain never recovers)."""
        return np.inf if self.p_off_on == 0 else 1.0 / self.p_off_on

    @classmethod
    def fit(cls, present: np.ndarray, segment_starts: np.ndarray,
            regions: Sequence[Region] = ()) -> Availability:
        """Fit the chain to the ``present`` mask of the grid's non-blind slots, segment by
        segment (a transition never crosses ``segment_starts``)."""
        on = np.asarray(present, dtype=bool)
        n = on.size
        cross = np.ones(max(n - 1, 0), dtype=bool)
        starts = np.asarray(segment_starts, dtype=np.int64)
        starts = starts[(starts > 0) & (starts < n)]
        cross[starts - 1] = False  # no transition from a segment's last slot to the next
        a, b = on[:-1][cross], on[1:][cross]
        n_on, n_off = int(a.sum()), int((~a).sum())
        p_on_off = float((a & ~b).sum() / n_on) if n_on else 0.0
        p_off_on = float((~a & b).sum() / n_off) if n_off else 1.0
        return cls(p_on_off, p_off_on, n, len(gap_lengths(on, starts)), tuple(regions))

    def blind(self, xy_m: np.ndarray) -> np.ndarray:
        """(N,) True where no region covers the location (all False without regions)."""
        return blind_mask(self.regions, xy_m)

    def camera_at(self, xy_m: np.ndarray, default: str) -> np.ndarray:
        """(N,) the first camera whose region covers each location, else ``default``."""
        xy = np.asarray(xy_m, dtype="float64").reshape(-1, 2)
        out = np.full(len(xy), default, dtype=object)
        todo = np.ones(len(xy), dtype=bool)
        for r in self.regions:
            hit = todo & r.contains(xy)
            out[hit] = r.camera
            todo &= ~hit
        return out

    def simulate(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n,) on/off mask of a chain started in its stationary distribution."""
        if n <= 0:
            return np.zeros(0, dtype=bool)
        if self.p_on_off == 0:
            return np.ones(n, dtype=bool)
        mean_cycle = 1.0 / self.p_on_off + self.mean_gap_slots
        runs = int(2 * n / mean_cycle) + 16
        first_on = rng.random() < self.on_fraction
        while True:  # a few draws of run lengths, not a loop over slots
            on_runs = rng.geometric(self.p_on_off, runs)
            off_runs = rng.geometric(self.p_off_on, runs) if self.p_off_on > 0 else \
                np.full(runs, n)
            lengths = (np.column_stack([on_runs, off_runs]) if first_on
                       else np.column_stack([off_runs, on_runs])).ravel()
            if lengths.sum() >= n:
                break
            runs *= 2
        states = np.tile([first_on, not first_on], runs)
        return np.repeat(states, lengths)[:n]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {"model": "two-state Markov chain per update slot",
                "p_on_off": self.p_on_off, "p_off_on": self.p_off_on,
                "on_fraction": self.on_fraction,
                "mean_gap_slots": None if not np.isfinite(self.mean_gap_slots)
                else self.mean_gap_slots,
                "slots": self.slots, "gaps": self.gaps,
                "blind_regions": [r.to_dict() for r in self.regions]}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Availability:
        """Inverse of :meth:`to_dict`."""
        return cls(float(d["p_on_off"]), float(d["p_off_on"]), int(d.get("slots", 0)),
                   int(d.get("gaps", 0)),
                   tuple(Region.from_table(r, key="blind_regions")
                         for r in d.get("blind_regions", [])))


def blind_mask(regions: Sequence[Region], xy_m: np.ndarray) -> np.ndarray:
    """(N,) True where no region covers the location [m] (all False without regions)."""
    xy = np.asarray(xy_m, dtype="float64").reshape(-1, 2)
    seen = np.zeros(len(xy), dtype=bool) if regions else np.ones(len(xy), dtype=bool)
    for r in regions:
        seen |= r.contains(xy)
    return ~seen


def gap_lengths(present: np.ndarray, segment_starts: np.ndarray) -> np.ndarray:
    """Lengths [slots] of the off runs inside segments (a run cut by a segment boundary
    counts as two; runs at a segment's edges count too)."""
    on = np.asarray(present, dtype=bool)
    if on.size == 0:
        return np.zeros(0, dtype=np.int64)
    starts = np.zeros(on.size, dtype=bool)
    s = np.asarray(segment_starts, dtype=np.int64)
    starts[s[(s >= 0) & (s < on.size)]] = True
    starts[0] = True
    off = ~on
    begin = off & (starts | np.r_[True, on[:-1]])
    run_id = np.cumsum(begin) - 1
    if not off.any():
        return np.zeros(0, dtype=np.int64)
    counts = np.bincount(run_id[off])
    return counts[counts > 0].astype(np.int64)
