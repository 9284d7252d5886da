"""Range logs of anchor-based UWB systems, turned into positions by multilateration.

A range log is a long table, one range per row::

    t,tag,anchor,range[,quality]
    1722.105,tag7,A1,5.213
    1722.109,tag7,A2,7.904

(columns mapped with ``columns = { t_s = "t", id = "tag", anchor = "anchor", range_m =
"range", quality = "q" }``; times and lengths in ``time_unit`` / ``length_unit``) with an
anchors file ``anchor,x_m,y_m[,z_m]`` in metres. The ranges of one tag are grouped into
fixes: a fix takes the ranges from its first one for ``window_s`` seconds (a round-robin
over the anchors); an anchor ranged twice in one fix keeps its last range (the earlier one
is counted as ``superseded_range``). Each fix is solved by
:func:`rtls_eval.multilateration.multilaterate` and returned as one position at the mean
time of its ranges.

Nothing is dropped silently: the ranges of a fix returned as one row are counted as
``combined_into_fix`` (all but one), those of fixes that cannot be estimated (too few
ranges, degenerate geometry) as ``not_estimable``, so ``lines_read - rows`` is the sum of
``skipped`` as for every reader.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from rtls_eval.choices import DEFAULT_WINDOW_S
from rtls_eval.exceptions import InputError, quote
from rtls_eval.io.dialect import TABLE_OPTIONS, TableOptions
from rtls_eval.io.meta import ReadMeta
from rtls_eval.io.registry import register_reader
from rtls_eval.io.tabular import (
    constant_labels,
    labels,
    numeric,
    read_table,
    resolve_columns,
    row_label,
    times_to_seconds,
)
from rtls_eval.multilateration import solve_fixes
from rtls_eval.schema import length_factor

#: Canonical columns a range log may map.
RANGE_COLUMNS: tuple[str, ...] = ("t_s", "id", "anchor", "range_m", "quality")
#: The documented short layout ``t, tag, anchor, range[, quality]``: canonical -> column
#: (read as such when no ``columns`` map is given and the file has these names).
SHORT_COLUMNS: dict[str, str] = {"t_s": "t", "id": "tag", "anchor": "anchor", "range_m": "range",
                                 "quality": "quality"}



def read_anchors(path: str | Path) -> pd.DataFrame:
    """Anchors: ``anchor, x_m, y_m`` and optionally ``z_m`` [m] (0 when absent).

    Raises
    ------
    InputError
        Missing columns, non-numeric coordinates (their line), an anchor named twice.
    """
    raw = read_table(path)
    cmap = resolve_columns(raw, None, path=path, required=("anchor", "x_m", "y_m"),
                           mappable=("anchor", "x_m", "y_m", "z_m"))
    names = [str(a).strip() for a in raw[cmap["anchor"]]]
    out = pd.DataFrame({"anchor": names,
                        "x_m": numeric(raw, cmap["x_m"], path=path, field="x_m"),
                        "y_m": numeric(raw, cmap["y_m"], path=path, field="y_m"),
                        "z_m": (numeric(raw, cmap["z_m"], path=path, field="z_m")
                                if "z_m" in cmap else np.zeros(len(raw)))})
    dup = out["anchor"].duplicated()
    if bool(dup.any()):
        i = int(np.flatnonzero(dup.to_numpy())[0])
        raise InputError(f"anchor {quote(names[i])} listed twice", path=path,
                         line=row_label(path, i), field="anchor")
    bad = np.flatnonzero(out[["x_m", "y_m", "z_m"]].isna().any(axis=1).to_numpy())
    if bad.size:
        raise InputError("anchor without a position", path=path,
                         line=row_label(path, int(bad[0])), field="x_m")
    return out


def fix_groups(t: np.ndarray, tag: np.ndarray, window_s: float) -> np.ndarray:
    """Fix number of each range (rows sorted by tag, then time): a fix takes a tag's ranges
    from its first one for ``window_s`` [s]."""
    fix = np.empty(t.size, dtype=np.int64)
    starts = np.flatnonzero(np.r_[True, tag[1:] != tag[:-1]])
    ends = np.r_[starts[1:], t.size]
    k = 0
    for lo, hi in zip(starts.tolist(), ends.tolist(), strict=True):  # per tag
        i = lo
        while i < hi:  # per fix: one search for its end
            j = lo + int(np.searchsorted(t[lo:hi], t[i] + window_s, "left"))
            j = max(j, i + 1)
            fix[i:j] = k
            k += 1
            i = j
    return fix


@register_reader("ranges", options={"anchors", "window_s", "dims", "tag_z_m", "huber_m",
                                    *TABLE_OPTIONS},
                 description="UWB range log (t, tag, anchor, range) + anchors file")
def read_ranges(
    path: str | Path,
    *,
    anchors: str | Path,
    columns: Mapping[str, str] | None = None,
    time_unit: str = "s",
    length_unit: str = "m",
    system: str = "uwb",
    source_name: str | None = None,
    window_s: float = DEFAULT_WINDOW_S,
    dims: int = 2,
    tag_z_m: float = 0.0,
    huber_m: float | str = "reject",
    **dialect: Any,
) -> tuple[pd.DataFrame, ReadMeta]:
    """Positions from a range log (see the module notes).

    Parameters
    ----------
    anchors
        The anchors file.
    window_s
        Length of one fix's round-robin [s] (> 0).
    dims, tag_z_m, huber_m
        As :func:`rtls_eval.multilateration.solve_fixes` (2D with the tag height known, or
        3D; "reject" (the default: least squares after dropping outlying ranges), "none"
        (least squares) or a Huber threshold [m]).

    Returns
    -------
    (pandas.DataFrame, ReadMeta)
        Canonical positions (``quality`` = GDOP of the fix), and the counts;
        ``meta.details`` holds the fixes, their reasons and convergence.

    Raises
    ------
    InputError
        A negative range or an anchor the anchors file does not hold (the line), a bad
        window.
    """
    if isinstance(window_s, bool) or not isinstance(window_s, int | float) or not window_s > 0:
        raise InputError(f"window_s must be a positive number of seconds, got {window_s!r}",
                         path=path, field="window_s")
    opts = TableOptions.from_options(dialect, path=path)
    anc = read_anchors(anchors)
    raw = read_table(path, opts)
    if columns is None and {"t", "anchor", "range"} <= set(map(str, raw.columns)):
        # the layout the module notes and ``rtls-eval locate --help`` show, read as named
        columns = {k: v for k, v in SHORT_COLUMNS.items() if v in set(map(str, raw.columns))}
    cmap = resolve_columns(raw, columns, path=path, required=("t_s", "anchor", "range_m"),
                           mappable=RANGE_COLUMNS)
    n = len(raw)
    lf = length_factor(length_unit, path=str(path))
    t = times_to_seconds(raw, cmap["t_s"], time_unit, path=path, options=opts)
    rng = numeric(raw, cmap["range_m"], path=path, field=cmap["range_m"]) * lf
    neg = np.flatnonzero(rng < 0)
    if neg.size:
        raise InputError(f"negative range {rng[neg[0]] / lf:g} ({neg.size} such row(s))",
                         path=path, line=row_label(path, int(neg[0])), field=cmap["range_m"])
    anchor = labels(raw[cmap["anchor"]])
    code = pd.Index(anc["anchor"]).get_indexer(anchor.categories.astype(str))
    if bool((code < 0).any()):
        missing = str(anchor.categories[int(np.flatnonzero(code < 0)[0])])
        i = int(np.flatnonzero(np.asarray(anchor == missing))[0])
        raise InputError(f"anchor {quote(missing)} is not in the anchors file {Path(anchors).name} "
                         f"(it holds {', '.join(anc['anchor'])})", path=path,
                         line=row_label(path, i), field=cmap["anchor"])
    a_idx = code[anchor.codes]
    tag = labels(raw[cmap["id"]]) if "id" in cmap else constant_labels(
        source_name or Path(path).stem, n)
    w = numeric(raw, cmap["quality"], path=path, field=cmap["quality"]) if (
        "quality" in cmap) else np.ones(n)
    skipped: dict[str, int] = {}
    bad_t, bad_r = np.isnan(t), ~np.isnan(t) & np.isnan(rng)
    for reason, m in (("nan_time", bad_t), ("nan_range", bad_r)):
        if m.any():
            skipped[reason] = int(m.sum())
    keep = np.flatnonzero(~(bad_t | bad_r))
    tc = np.asarray(tag.codes)[keep]
    order = keep[np.lexsort((t[keep], tc))]
    tt, tg = t[order], np.asarray(tag.codes)[order]
    fix = fix_groups(tt, tg, float(window_s))
    n_fix = int(fix.max()) + 1 if fix.size else 0
    mat = np.full((n_fix, len(anc)), np.nan)
    wt = np.zeros((n_fix, len(anc)))
    ai = a_idx[order]
    # an anchor ranged twice in one fix: the later range (rows are in time order) wins
    later = pd.DataFrame({"f": fix, "a": ai}).duplicated(keep="last").to_numpy()
    if later.any():
        skipped["superseded_range"] = int(later.sum())
    use = ~later
    mat[fix[use], ai[use]] = rng[order][use]
    wt[fix[use], ai[use]] = w[order][use]
    per_fix = np.bincount(fix[use], minlength=n_fix)
    t_fix = np.bincount(fix, weights=tt, minlength=n_fix) / np.maximum(
        np.bincount(fix, minlength=n_fix), 1)
    tag_fix = np.zeros(n_fix, dtype=np.int64)
    tag_fix[fix] = tg
    try:
        fx, plain, solver = solve_fixes(mat, anc[["x_m", "y_m", "z_m"]].to_numpy(), dims=dims,
                                        tag_z_m=tag_z_m, weights=wt, huber_m=huber_m)
    except InputError as exc:
        raise InputError(exc.detail, path=path, field=exc.field) from None
    est = fx.estimable
    lost = int(per_fix[~est].sum())
    if lost:
        skipped["not_estimable"] = lost
    combined = int((per_fix[est] - 1).sum())
    if combined:
        skipped["combined_into_fix"] = combined
    sel = np.flatnonzero(est)
    sel = sel[np.argsort(t_fix[sel], kind="stable")]
    pos = fx.position_m[sel]
    df = pd.DataFrame({
        "t_s": t_fix[sel], "system": constant_labels(system, sel.size),
        "id": pd.Categorical.from_codes(tag_fix[sel], categories=tag.categories),
        "x_m": pos[:, 0], "y_m": pos[:, 1],
        "z_m": pos[:, 2] if dims == 3 else np.full(sel.size, float(tag_z_m)),
        "quality": fx.gdop[sel]})
    if solver.rule != "none":  # the plain least-squares positions beside: the run compares
        df["x_ls_m"] = plain.position_m[sel, 0]
        df["y_ls_m"] = plain.position_m[sel, 1]
    reasons = {r: int(np.count_nonzero(fx.reason == r)) for r in set(fx.reason) if r}
    notes = [f"{n_fix} fixes from {n} ranges ({len(anc)} anchors, window {window_s:g} s); "
             f"quality = GDOP", solver.describe()]
    if reasons:
        notes.append("fixes not estimable: " + ", ".join(f"{k}={v}" for k, v in
                                                         sorted(reasons.items())))
    slow = int(np.count_nonzero(est & ~fx.converged))
    if slow:
        notes.append(f"{slow} fix(es) did not converge within the iteration cap")
    meta = ReadMeta(format="ranges", path=str(path), lines_read=n, rows=len(df),
                    skipped=skipped, notes=tuple(notes),
                    details={"fixes": n_fix, "not_estimable": reasons,
                             "solver": solver.to_dict(),
                             "not_converged": slow,
                             "gdop_median": float(np.median(fx.gdop[sel])) if sel.size
                             else None})
    assert meta.lines_read - meta.rows == sum(skipped.values())
    return df, meta
