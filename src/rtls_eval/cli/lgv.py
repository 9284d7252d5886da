"""``rtls-eval lgv simulate | evaluate | locate``: the LGV-mounted three-anchor localizers."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from rtls_eval.cli._app import JsonOut, app, emit_json, out_console, progress
from rtls_eval.fileio import staged_file, staged_folder

#: What ``rtls-eval lgv evaluate`` writes in its folder.
LGV_OUTPUTS = ("positions.csv", "errors.csv", "counts.json", "figures")

lgv_app = typer.Typer(help="LGV-mounted three-anchor UWB localizers (Monica & Ferrari 2020).",
                      no_args_is_help=True)
app.add_typer(lgv_app, name="lgv")


@lgv_app.command("simulate")
def lgv_simulate(
    out: Annotated[Path, typer.Option("--out", "-o", help="Rounds CSV to write.")]
    = Path("lgv_rounds.csv"),
    rounds: Annotated[int, typer.Option(min=1, help="Rounds per position (paper: 100).")] = 100,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
) -> None:
    """Simulate ranging rounds at the 66 evaluation positions (LOS/NLOS, vPeak, dropouts)."""
    from rtls_eval.lgv.evaluate import default_positions  # the library: when a command runs
    from rtls_eval.lgv.simulate import simulate_rounds

    df = simulate_rounds(default_positions(), rounds, rng=seed)
    with staged_file(out) as tmp:
        df.to_csv(tmp, index=False)
    out_console.print(f"wrote {len(df)} rounds at {df['position'].nunique()} positions to "
                      f"{out}", highlight=False)


@lgv_app.command("evaluate")
def lgv_evaluate(
    rounds_csv: Annotated[Path | None, typer.Argument(
        help="Rounds with true positions (default: simulate them).")] = None,
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")] = Path("lgv"),
    rounds: Annotated[int, typer.Option(min=1,
                                        help="Rounds per position when simulating.")] = 100,
    seed: Annotated[int, typer.Option(help="Random seed when simulating.")] = 0,
    figures: Annotated[bool, typer.Option("--figures/--no-figures")] = True,
    svg: Annotated[bool, typer.Option("--svg", help="SVG figures too.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print the counts as JSON.")]
    = False,
) -> None:
    """The paper's experiment: d_avg per position for both algorithms (and NLLS), counts,
    Figs. 4, 7, 8 and the CRB map."""
    from rtls_eval.io.p410 import read_truth_rounds
    from rtls_eval.lgv.evaluate import default_positions, evaluate_rounds
    from rtls_eval.lgv.simulate import simulate_rounds
    from rtls_eval.output.writers import dumps

    with progress(quiet or json_out) as say:
        if rounds_csv is None:
            say("simulating rounds")
            df = simulate_rounds(default_positions(), rounds, rng=seed)
        else:
            df = read_truth_rounds(rounds_csv)
        say("locating")
        ev = evaluate_rounds(df)
        with staged_folder(out, owned=LGV_OUTPUTS) as tmp:
            ev.positions.to_csv(tmp / "positions.csv", index=False)
            ev.errors.to_csv(tmp / "errors.csv", index=False)
            (tmp / "counts.json").write_bytes(dumps(ev.counts))
            if figures:
                say("drawing figures")
                from rtls_eval.output.lgv_figures import save_all  # matplotlib: only when drawn

                save_all(ev, tmp / "figures", svg=svg)
    if json_out:
        sys.stdout.buffer.write(dumps(ev.counts))
        return
    t = Table(title="LGV localizers: positions by d_avg (of "
              f"{ev.counts['positions']})", title_justify="left")
    for col in ("algorithm", "< 20 cm", "< 40 cm", "> 1 m", "availability"):
        t.add_column(col, justify="right")
    for alg in ("distance", "vpeak", "nlls"):
        c = ev.counts[alg]
        t.add_row(alg, str(c["below_20cm"]), str(c["below_40cm"]), str(c["above_1m"]),
                  f"{c['availability']:.1%}")
    out_console.print(t)
    v = ev.counts["vpeak_vs_distance"]
    out_console.print(f"vPeak vs distance-based: better at {v['better']}, worse at "
                      f"{v['worse']}, similar at {v['similar']} positions ({v['rule']})",
                      highlight=False)
    for x, y in ((-3.0, 8.0), (-1.0, -3.0)):
        r = ev.at(x, y)
        out_console.print(f"u = [{x:g}, {y:g}]: d_avg {r['d_avg_distance_m']:.2f} m -> "
                          f"{r['d_avg_vpeak_m']:.2f} m, max {r['d_max_distance_m']:.2f} m -> "
                          f"{r['d_max_vpeak_m']:.2f} m", highlight=False)
    out_console.print(f"written to {out}/ (positions.csv, errors.csv, counts.json"
                      + (", figures/)" if figures else ")"), highlight=False)


@lgv_app.command("locate")
def lgv_locate(
    source: Annotated[list[Path], typer.Argument(
        help="A rounds CSV (r0_m, r1_m, r2_m[, vpeak0..2]), one P410 log with RequesterId, "
             "or three P410 logs (AN0 AN1 AN2).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Estimates CSV.")]
    = Path("lgv_estimates.csv"),
    vpeak: Annotated[bool, typer.Option("--vpeak/--no-vpeak",
                                        help="Listing 2 (default) or Listing 1.")] = True,
    anchor_ids: Annotated[str | None, typer.Option(
        help="For one log: requester ids of AN0,AN1,AN2, e.g. 101,102,103.")] = None,
    d_th: Annotated[float, typer.Option(help="Distance threshold [m].")] = 0.5,
    vpeak_th: Annotated[float, typer.Option(help="vPeak threshold.")] = 5000.0,
    json_out: JsonOut = False,
) -> None:
    """Locate targets from recorded rounds; writes x_m, y_m (vehicle frame) and the branch."""
    from rtls_eval.io.p410 import parse_anchor_ids, read_rounds
    from rtls_eval.lgv.localizers import locate_rounds

    ids = parse_anchor_ids(anchor_ids) if anchor_ids is not None else None
    df, meta = read_rounds(source, anchor_ids=ids)
    table = str(source[0]) if meta is None else None  # a rounds table: errors name its lines
    est, res = locate_rounds(df, vpeak=vpeak, d_th=d_th, vpeak_th=vpeak_th, path=table)
    with staged_file(out) as tmp:
        est.to_csv(tmp, index=False)
    n_ok = int(res.estimable.sum())
    if json_out:
        emit_json({"out": str(out), "rounds": len(est), "located": n_ok,
                   "branches": res.branch_counts(),
                   "skipped": {} if meta is None else dict(meta.skipped)})
        return
    out_console.print(f"{len(est)} rounds, {n_ok} located ({n_ok / max(len(est), 1):.1%}); "
                      f"wrote {out}", highlight=False)
    if meta is not None and meta.skipped:
        out_console.print("  skipped: " + ", ".join(f"{k}={v}" for k, v in meta.skipped.items()),
                          highlight=False)
