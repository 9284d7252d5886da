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

import re
from collections.abc import Callable, Mapping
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
from rtls_eval.schema import Unit, length_factor
from rtls_eval.tdoa import SPEED_OF_LIGHT_M_S, solve_tdoa_fixes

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


def anchor_index(anchor: pd.Categorical, anchors: pd.DataFrame, *, source: str,
                 path: str | Path, line: Callable[[int], int], field: str) -> np.ndarray:
    """The row of ``anchors`` of each range's anchor label.

    Raises
    ------
    InputError
        An anchor ``anchors`` (read from ``source``) does not hold, naming its first line.
    """
    code = pd.Index(anchors["anchor"]).get_indexer(anchor.categories.astype(str))
    if bool((code < 0).any()):
        missing = str(anchor.categories[int(np.flatnonzero(code < 0)[0])])
        i = int(np.flatnonzero(np.asarray(anchor == missing))[0])
        raise InputError(f"anchor {quote(missing)} is not in the anchors file {source} (it "
                         f"holds {', '.join(anchors['anchor'])})", path=path, line=line(i),
                         field=field)
    return np.asarray(code[anchor.codes])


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


#: How the ranges of a tag are grouped into fixes (``fix = ...``).
FIX_MODES: tuple[str, ...] = ("window", "sliding", "row")


def fix_runs(keys: tuple[np.ndarray, ...]) -> np.ndarray:
    """Fix number of each range (rows sorted by ``keys``): one fix per run of equal keys
    (``fix = "row"``: the ranges of one tag at one time, or of one row of a wide table)."""
    n = keys[0].size
    new = np.zeros(n, dtype=bool)
    if n:
        new[0] = True
        for k in keys:
            new[1:] |= k[1:] != k[:-1]
    return np.cumsum(new) - 1


def sliding_fixes(t: np.ndarray, tag: np.ndarray, anchor: np.ndarray, ranges: np.ndarray,
                  weights: np.ndarray, n_anchors: int, window_s: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A fix at each range (rows sorted by tag, then time), from the latest range of each
    anchor of the same tag within ``window_s`` before it (``fix = "sliding"``: a system
    ranging one anchor per update).

    Returns
    -------
    (ranges, weights, t_fix)
        One row per range: the range of each anchor in its fix (NaN: none in the window)
        [m], their weights, and the fix's time, the mean of its ranges' times [s].
    """
    n = t.size
    idx = np.arange(n)
    starts = np.flatnonzero(np.r_[True, tag[1:] != tag[:-1]]) if n else np.empty(0, int)
    first = starts[np.searchsorted(starts, idx, "right") - 1] if n else idx
    mat = np.full((n, n_anchors), np.nan)
    wt = np.zeros((n, n_anchors))
    t_sum = np.zeros(n)
    count = np.zeros(n)
    for a in range(n_anchors):
        last = np.maximum.accumulate(np.where(anchor == a, idx, -1)) if n else idx
        ok = (last >= first) & (t - t[np.maximum(last, 0)] <= window_s)
        src = last[ok]
        mat[ok, a] = ranges[src]
        wt[ok, a] = weights[src]
        t_sum[ok] += t[src]
        count[ok] += 1
    return mat, wt, t_sum / np.maximum(count, 1)


def template_pattern(template: str, *, path: str | Path) -> re.Pattern[str]:
    """The column names a wide table's ``range_columns`` template matches (``{anchor}``
    and optionally ``{tag}`` stand for the names: ``"{anchor}-{tag}"`` matches
    ``A1-T7``).

    Raises
    ------
    InputError
        A template without ``{anchor}``, or with another field.
    """
    parts = re.split(r"(\{[^{}]*\})", template)
    fields = [x for x in parts if x.startswith("{")]
    if "{anchor}" not in fields or any(f not in ("{anchor}", "{tag}") for f in fields) or (
            len(fields) != len(set(fields))):
        raise InputError(f"range_columns must be a template with {{anchor}} (and optionally "
                         f"{{tag}}) once each, e.g. \"{{anchor}}-{{tag}}\"; got "
                         f"{quote(template)}", path=path, field="range_columns")
    rx = "".join(f"(?P<{x[1:-1]}>.+?)" if x.startswith("{") else re.escape(x) for x in parts)
    return re.compile(rx)


def _wide_to_long(raw: pd.DataFrame, template: str, cmap: Mapping[str, str], *,
                  path: str | Path, source_name: str) -> tuple[pd.DataFrame, int]:
    """A wide range table (one column per anchor-tag pair) as the long layout: ``t``,
    ``tag``, ``anchor``, ``range`` and the file row of each range; empty cells (a pair not
    ranged in that row) are not ranges. Returns the long table and the empty cells."""
    rx = template_pattern(template, path=path)
    used = set(cmap.values())
    matched = [(c, m) for c in map(str, raw.columns) if c not in used
               for m in [rx.fullmatch(c)] if m is not None]
    if not matched:
        raise InputError(f"no column matches range_columns = {quote(template)}; file "
                         f"columns: {', '.join(map(str, raw.columns))}", path=path,
                         field="range_columns")
    t_col = cmap["t_s"]
    parts = []
    empty = 0
    for c, m in matched:
        v = numeric(raw, c, path=path, field=c)
        has = ~np.isnan(v)
        empty += int((~has).sum())
        rows = np.flatnonzero(has)
        tag = m.groupdict().get("tag") or source_name
        parts.append(pd.DataFrame({"t": raw[t_col].to_numpy()[rows], "tag": tag,
                                   "anchor": m.group("anchor"), "range": v[rows],
                                   "row": rows}))
    long = pd.concat(parts, ignore_index=True).sort_values(["row"], kind="stable")
    return long.reset_index(drop=True), empty


def _anchors_from_rows(raw: pd.DataFrame, anchor_columns: Mapping[str, str], anchor: Any,
                       lf: float, *, path: str | Path) -> pd.DataFrame:
    """Anchor positions from columns of the range rows (``anchor_columns = { x_m = "ax",
    y_m = "ay" }``), one per anchor; an anchor whose rows disagree by more than 1 mm is
    an error naming two of its lines."""
    if not isinstance(anchor_columns, Mapping) or not {"x_m", "y_m"} <= set(anchor_columns) or (
            set(anchor_columns) - {"x_m", "y_m", "z_m"}) or not all(
            isinstance(v, str) for v in anchor_columns.values()):
        raise InputError("anchor_columns must map x_m, y_m (and optionally z_m) to columns "
                         "of the range rows", path=path, field="anchor_columns")
    codes = np.asarray(anchor.codes)
    out: dict[str, Any] = {"anchor": [str(c) for c in anchor.categories]}
    for canon in ("x_m", "y_m", "z_m"):
        col = anchor_columns.get(canon)
        if col is None:
            out[canon] = np.zeros(len(out["anchor"]))
            continue
        if col not in raw.columns:
            raise InputError(f"anchor_columns.{canon} names {quote(col)}, which is not in "
                             f"the file; file columns: {', '.join(map(str, raw.columns))}",
                             path=path, field=f"anchor_columns.{canon}")
        v = numeric(raw, col, path=path, field=col) * lf
        k = len(out["anchor"])
        lo = np.full(k, np.inf)
        hi = np.full(k, -np.inf)
        np.minimum.at(lo, codes, v)
        np.maximum.at(hi, codes, v)
        bad = np.flatnonzero(~(hi - lo <= 1e-3))
        if bad.size:
            a = int(bad[0])
            rows = np.flatnonzero(codes == a)
            vals = v[rows]
            i, j = int(rows[np.nanargmin(vals)]), int(rows[np.nanargmax(vals)])
            raise InputError(f"anchor {quote(out['anchor'][a])} is at {canon} = {v[i]:g} m on "
                             f"line {row_label(path, i)} and {v[j]:g} m on line "
                             f"{row_label(path, j)}: anchors must stand still", path=path,
                             line=row_label(path, j), field=col)
        out[canon] = lo
    return pd.DataFrame(out)


@register_reader("ranges", options={"anchors", "window_s", "dims", "tag_z_m", "huber_m",
                                    "fix", "range_columns", "anchor_columns",
                                    *TABLE_OPTIONS},
                 description="UWB range log (t, tag, anchor, range) + anchors file")
def read_ranges(
    path: str | Path,
    *,
    anchors: str | Path | None = None,
    columns: Mapping[str, str] | None = None,
    time_unit: Unit = "s",
    length_unit: Unit = "m",
    system: str = "uwb",
    source_name: str | None = None,
    window_s: float = DEFAULT_WINDOW_S,
    dims: int = 2,
    tag_z_m: float = 0.0,
    huber_m: float | str = "reject",
    fix: str | None = None,
    range_columns: str | None = None,
    anchor_columns: Mapping[str, str] | None = None,
    **dialect: Any,
) -> tuple[pd.DataFrame, ReadMeta]:
    """Positions from a range log (see the module notes).

    Parameters
    ----------
    anchors
        The anchors file (or ``anchor_columns``).
    window_s
        Length of one fix's round-robin [s] (> 0); with ``fix = "sliding"`` how old the
        latest range of an anchor may be.
    dims, tag_z_m, huber_m
        As :func:`rtls_eval.multilateration.solve_fixes` (2D with the tag height known, or
        3D; "reject" (the default: least squares after dropping outlying ranges), "none"
        (least squares) or a Huber threshold [m]).
    fix
        How a tag's ranges become fixes: "window" (disjoint groups of ``window_s``, the
        default of a long table), "sliding" (a fix at each new range from the latest range
        of each anchor within ``window_s``) or "row" (the ranges of one row of a wide
        table, or of one time of a long one; the default of a wide table).
    range_columns
        A wide table: the template of its range columns, ``"{anchor}-{tag}"`` (or
        ``"{anchor}"`` for one tag), matched against the column names.
    anchor_columns
        Anchor positions from columns of the range rows, ``{ x_m = "ax", y_m = "ay" }``
        (in ``length_unit``), instead of an anchors file.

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
    mode = fix or ("row" if range_columns is not None else "window")
    if mode not in FIX_MODES:
        raise InputError(f"fix must be one of {', '.join(FIX_MODES)}, got {quote(fix)}",
                         path=path, field="fix")
    if (anchors is None) == (anchor_columns is None):
        raise InputError("give the anchors once: an anchors file (anchors = ...) or columns "
                         "of the range rows (anchor_columns = { x_m = ..., y_m = ... })",
                         path=path, field="anchors")
    if range_columns is not None and anchor_columns is not None:
        raise InputError("a wide table's anchors come from an anchors file (anchor_columns "
                         "are for long range logs)", path=path, field="anchor_columns")
    opts = TableOptions.from_options(dialect, path=path)
    raw = read_table(path, opts)
    read_attrs = dict(raw.attrs)  # other_record counts of the file as read
    lf = length_factor(length_unit, path=str(path))
    row_of: np.ndarray | None = None
    empty_cells = 0
    if range_columns is not None:
        cmap0 = resolve_columns(raw, {k: v for k, v in (columns or {}).items()
                                      if k == "t_s"} or None, path=path,
                                required=("t_s",), mappable=("t_s",))
        raw, empty_cells = _wide_to_long(raw, range_columns, cmap0, path=path,
                                         source_name=source_name or Path(path).stem)
        row_of = raw["row"].to_numpy()
        columns = {"t_s": "t", "id": "tag", "anchor": "anchor", "range_m": "range"}
    if columns is None and {"t", "anchor", "range"} <= set(map(str, raw.columns)):
        # the layout the module notes and ``rtls-eval locate --help`` show, read as named
        columns = {k: v for k, v in SHORT_COLUMNS.items() if v in set(map(str, raw.columns))}
    cmap = resolve_columns(raw, columns, path=path, required=("t_s", "anchor", "range_m"),
                           mappable=RANGE_COLUMNS)

    def line(i: int) -> int:  # a range's file line (a wide table: its row's)
        return row_label(path, int(row_of[i]) if row_of is not None else i)

    n = len(raw)
    t = times_to_seconds(raw, cmap["t_s"], time_unit, path=path, options=opts)
    rng = numeric(raw, cmap["range_m"], path=path, field=cmap["range_m"]) * lf
    neg = np.flatnonzero(rng < 0)
    if neg.size:
        raise InputError(f"negative range {rng[neg[0]] / lf:g} ({neg.size} such row(s))",
                         path=path, line=line(int(neg[0])), field=cmap["range_m"])
    anchor = labels(raw[cmap["anchor"]])
    if anchor_columns is not None:
        anc = _anchors_from_rows(raw, anchor_columns, anchor, lf, path=path)
        anchors_from = "columns " + ", ".join(anchor_columns.values())
    else:
        assert anchors is not None
        anc = read_anchors(anchors)
        anchors_from = Path(anchors).name
    a_idx = anchor_index(anchor, anc, source=anchors_from, path=path, line=line,
                         field=cmap["anchor"])
    tag = labels(raw[cmap["id"]]) if "id" in cmap else constant_labels(
        source_name or Path(path).stem, n)
    w = numeric(raw, cmap["quality"], path=path, field=cmap["quality"]) if (
        "quality" in cmap) else np.ones(n)
    notes = list(read_attrs.get("notes", ()))
    if row_of is not None:
        notes.append(f"wide table: {n} ranges in {len(set(row_of.tolist()))} rows of "
                     f"range columns {range_columns!r} ({empty_cells} empty cells: pairs not "
                     "ranged in their row)")
    xyz = anc[["x_m", "y_m", "z_m"]].to_numpy()

    def solve(mat: np.ndarray, wt: np.ndarray) -> tuple[Any, Any, Any]:
        return solve_fixes(mat, xyz, dims=dims, tag_z_m=tag_z_m, weights=wt, huber_m=huber_m)

    return solve_log(path=path, fmt="ranges", t=t, value=rng, key=a_idx, n_keys=len(anc),
                     tag=tag, weights=w, mode=mode, window_s=float(window_s), row_of=row_of,
                     skipped=dict(read_attrs.get("skipped", {})), notes=notes, solve=solve,
                     what=f"ranges ({len(anc)} anchors from {anchors_from}", system=system,
                     dims=dims, tag_z_m=tag_z_m, value_name="range")


def solve_log(*, path: str | Path, fmt: str, t: np.ndarray, value: np.ndarray,
              key: np.ndarray, n_keys: int, tag: pd.Categorical, weights: np.ndarray,
              mode: str, window_s: float, row_of: np.ndarray | None,
              skipped: dict[str, int], notes: list[str],
              solve: Callable[[np.ndarray, np.ndarray], tuple[Any, Any, Any]], what: str,
              system: str, dims: int, tag_z_m: float, value_name: str
              ) -> tuple[pd.DataFrame, ReadMeta]:
    """Group a measurement log's rows into fixes and solve them: the part of the range
    and TDoA readers after their columns are read. ``key``: each row's measurement column
    (its anchor, or anchor pair) of ``n_keys``; ``value``: its range or difference [m];
    ``skipped``: the counts so far (``other_record``), all counted in ``lines_read``."""
    n = t.size
    n_other = sum(skipped.values())
    bad_t, bad_v = np.isnan(t), ~np.isnan(t) & np.isnan(value)
    for reason, m in (("nan_time", bad_t), (f"nan_{value_name}", bad_v)):
        if m.any():
            skipped[reason] = int(m.sum())
    keep = np.flatnonzero(~(bad_t | bad_v))
    tc = np.asarray(tag.codes)[keep]
    order = keep[np.lexsort((t[keep], tc))]
    tt, tg = t[order], np.asarray(tag.codes)[order]
    ai = key[order]
    if mode == "sliding":
        mat, wt, t_fix = sliding_fixes(tt, tg, ai, value[order], weights[order], n_keys,
                                       window_s)
        n_fix = tt.size
        per_fix = np.ones(n_fix, dtype=np.int64)
        tag_fix = tg.astype(np.int64)
    else:
        if mode == "row":
            group = row_of[order] if row_of is not None else tt
            fixno = fix_runs((tg, group))
        else:
            fixno = fix_groups(tt, tg, window_s)
        n_fix = int(fixno.max()) + 1 if fixno.size else 0
        mat = np.full((n_fix, n_keys), np.nan)
        wt = np.zeros((n_fix, n_keys))
        # a measurement repeated in one fix: the later one (rows are in time order) wins
        later = pd.DataFrame({"f": fixno, "a": ai}).duplicated(keep="last").to_numpy()
        if later.any():
            skipped[f"superseded_{value_name}"] = int(later.sum())
        use = ~later
        mat[fixno[use], ai[use]] = value[order][use]
        wt[fixno[use], ai[use]] = weights[order][use]
        per_fix = np.bincount(fixno[use], minlength=n_fix)
        t_fix = np.bincount(fixno, weights=tt, minlength=n_fix) / np.maximum(
            np.bincount(fixno, minlength=n_fix), 1)
        tag_fix = np.zeros(n_fix, dtype=np.int64)
        tag_fix[fixno] = tg
    try:
        fx, plain, solver = solve(mat, wt)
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
    how = {"window": f"window {window_s:g} s",
           "sliding": f"a fix at each {value_name} from the latest of each "
                      f"{'anchor' if value_name == 'range' else 'pair'} within {window_s:g} s",
           "row": "one fix per row" if row_of is not None else "one fix per time"}[mode]
    notes = [*notes, f"{n_fix} fixes from {n} {what}; fix = {mode!r}: {how}); "
             "quality = GDOP", solver.describe()]
    if reasons:
        notes.append("fixes not estimable: " + ", ".join(f"{k}={v}" for k, v in
                                                         sorted(reasons.items())))
    slow = int(np.count_nonzero(est & ~fx.converged))
    if slow:
        notes.append(f"{slow} fix(es) did not converge within the iteration cap")
    meta = ReadMeta(format=fmt, path=str(path), lines_read=n + n_other, rows=len(df),
                    skipped=skipped, notes=tuple(notes),
                    details={"fixes": n_fix, "fix": mode, "not_estimable": reasons,
                             "solver": solver.to_dict(),
                             "not_converged": slow,
                             "gdop_median": float(np.median(fx.gdop[sel])) if sel.size
                             else None})
    assert meta.lines_read - meta.rows == sum(skipped.values())
    return df, meta


#: Canonical columns a TDoA log may map (``tdoa_m`` or ``tdoa_s``).
TDOA_COLUMNS: tuple[str, ...] = ("t_s", "id", "anchor_a", "anchor_b", "tdoa_m", "tdoa_s",
                                 "quality")


@register_reader("tdoa", options={"anchors", "window_s", "dims", "tag_z_m", "huber_m", "fix",
                                  *TABLE_OPTIONS},
                 description="UWB TDoA log (t, tag, anchor_a, anchor_b, tdoa) + anchors file")
def read_tdoa(
    path: str | Path,
    *,
    anchors: str | Path,
    columns: Mapping[str, str] | None = None,
    time_unit: Unit = "s",
    length_unit: Unit = "m",
    system: str = "uwb",
    source_name: str | None = None,
    window_s: float = DEFAULT_WINDOW_S,
    dims: int = 2,
    tag_z_m: float = 0.0,
    huber_m: float | str = "reject",
    fix: str = "window",
    **dialect: Any,
) -> tuple[pd.DataFrame, ReadMeta]:
    """Positions from a TDoA log by hyperbolic multilateration (:mod:`rtls_eval.tdoa`).

    One time difference per row: ``columns = { t_s = ..., id = ..., anchor_a = ...,
    anchor_b = ..., tdoa_m = ... }`` with ``tdoa_m = |p - anchor_b| - |p - anchor_a|`` in
    ``length_unit``, or ``tdoa_s`` (seconds, times the speed of light). The anchors file,
    ``fix`` modes ("window", "sliding": the latest difference of each anchor pair within
    ``window_s``, "row": the differences of one time), ``dims``, ``tag_z_m`` and the loss
    ``huber_m`` are those of :func:`read_ranges`; the counts follow its rules
    (``nan_tdoa``, ``superseded_tdoa``, ``combined_into_fix``, ``not_estimable``).

    Raises
    ------
    InputError
        An anchor the anchors file does not hold, a pair of one anchor with itself (the
        line), neither or both of ``tdoa_m`` and ``tdoa_s``.
    """
    if isinstance(window_s, bool) or not isinstance(window_s, int | float) or not window_s > 0:
        raise InputError(f"window_s must be a positive number of seconds, got {window_s!r}",
                         path=path, field="window_s")
    if fix not in FIX_MODES:
        raise InputError(f"fix must be one of {', '.join(FIX_MODES)}, got {quote(fix)}",
                         path=path, field="fix")
    opts = TableOptions.from_options(dialect, path=path)
    raw = read_table(path, opts)
    read_attrs = dict(raw.attrs)
    value_cols = [c for c in ("tdoa_m", "tdoa_s") if c in (columns or {}) or (
        columns is None and c in raw.columns)]
    if len(value_cols) != 1:
        raise InputError("a TDoA log maps exactly one of tdoa_m (metres) or tdoa_s "
                         "(seconds) in columns", path=path, field="columns")
    cmap = resolve_columns(raw, columns, path=path,
                           required=("t_s", "anchor_a", "anchor_b", value_cols[0]),
                           mappable=TDOA_COLUMNS)
    n = len(raw)
    t = times_to_seconds(raw, cmap["t_s"], time_unit, path=path, options=opts)
    v = numeric(raw, cmap[value_cols[0]], path=path, field=cmap[value_cols[0]])
    d = v * SPEED_OF_LIGHT_M_S if value_cols[0] == "tdoa_s" else v * length_factor(
        length_unit, path=str(path))
    anc = read_anchors(anchors)
    ends = [anchor_index(labels(raw[cmap[side]]), anc, source=Path(anchors).name, path=path,
                         line=lambda i: row_label(path, i), field=cmap[side])
            for side in ("anchor_a", "anchor_b")]
    same = np.flatnonzero(ends[0] == ends[1])
    if same.size:
        raise InputError("a time difference between an anchor and itself", path=path,
                         line=row_label(path, int(same[0])), field=cmap["anchor_b"])
    pair_key = ends[0] * len(anc) + ends[1]
    uniq, key = np.unique(pair_key, return_inverse=True)
    pairs = np.c_[uniq // len(anc), uniq % len(anc)]
    tag = labels(raw[cmap["id"]]) if "id" in cmap else constant_labels(
        source_name or Path(path).stem, n)
    w = numeric(raw, cmap["quality"], path=path, field=cmap["quality"]) if (
        "quality" in cmap) else np.ones(n)
    xyz = anc[["x_m", "y_m", "z_m"]].to_numpy()

    def solve(mat: np.ndarray, wt: np.ndarray) -> tuple[Any, Any, Any]:
        return solve_tdoa_fixes(mat, pairs, xyz, dims=dims, tag_z_m=tag_z_m, weights=wt,
                                huber_m=huber_m)

    return solve_log(path=path, fmt="tdoa", t=t, value=d, key=np.asarray(key), n_keys=len(uniq),
                     tag=tag, weights=w, mode=fix, window_s=float(window_s), row_of=None,
                     skipped=dict(read_attrs.get("skipped", {})),
                     notes=list(read_attrs.get("notes", ())), solve=solve,
                     what=f"time differences ({len(uniq)} anchor pairs of {len(anc)} anchors "
                          f"from {Path(anchors).name}", system=system, dims=dims,
                     tag_z_m=tag_z_m, value_name="tdoa")
