"""``rtls-eval cameras [show] CAMPAIGN`` and ``rtls-eval cameras calibrate CAMPAIGN``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table
from typer.core import TyperGroup

from rtls_eval.cli._app import JsonOut, app, emit_json, out_console, progress
from rtls_eval.fileio import atomic_write, staged_folder

if TYPE_CHECKING:
    import pandas as pd

    from rtls_eval.results import CameraEvaluation


class _ShowByDefault(TyperGroup):
    """A group whose first argument, when it is not a subcommand, goes to ``show``
    (so ``rtls-eval cameras CAMPAIGN`` is ``rtls-eval cameras show CAMPAIGN``)."""

    def parse_args(self, ctx: Any, args: list[str]) -> list[str]:
        if args and args[0] not in self.commands and args[0] not in ("--help", "-h"):
            args = ["show", *args]
        return super().parse_args(ctx, args)


cameras_app = typer.Typer(cls=_ShowByDefault, no_args_is_help=True,
                          help="Per-camera accuracy and best-camera selection (paper "
                               "Algorithm 1, Fig. 11).")
app.add_typer(cameras_app, name="cameras")

Manifest = Annotated[Path, typer.Argument(help="Static campaign manifest with per-camera "
                                               "detections.")]
Configuration = Annotated[str | None, typer.Option(
    "--configuration", help="Static configuration to use.")]


@cameras_app.command("calibrate")
def calibrate(
    campaign: Manifest,
    out: Annotated[Path, typer.Option("--out", "-o", help="Calibration JSON to write.")]
    = Path("cameras.json"),
    configuration: Configuration = None,
    json_out: JsonOut = False,
) -> None:
    """Store the calibration that ``cameras = "cameras.json"`` in a source applies."""
    from rtls_eval.engine import evaluate_cameras  # the library: when a command runs

    ev = evaluate_cameras(campaign, configuration=configuration)
    atomic_write(out, ev.calibration.to_json())
    if json_out:
        emit_json({"calibration": str(out), "points": len(ev.calibration.points),
                   "configuration": ev.configuration})
        return
    out_console.print(f"calibration of {len(ev.calibration.points)} points written to {out}",
                      highlight=False)


@cameras_app.command("show")
def show(
    campaign: Manifest,
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")] = Path("cameras"),
    configuration: Configuration = None,
    json_out: JsonOut = False,
) -> None:
    """Print per point each camera's accuracy and the selected camera, and the fused CV
    against the averaging baseline; write DIR/cameras.csv and DIR/fig11_cameras.png."""
    from rtls_eval.engine import evaluate_cameras
    from rtls_eval.output.plotting import fig11

    with progress(json_out) as say:
        say("per-camera accuracy and selection")
        ev = evaluate_cameras(campaign, configuration=configuration)
    tab = ev.table()
    with staged_folder(out, owned=("cameras.csv", "fig11_cameras.png")) as tmp:
        tab.to_csv(tmp / "cameras.csv")
        ax = fig11(ev)
        ax.figure.tight_layout()
        ax.figure.savefig(tmp / "fig11_cameras.png", dpi=120)
    if json_out:
        emit_json({"configuration": ev.configuration,
                   "points": json.loads(tab.to_json(orient="index")),
                   "fused_m": ev.fused.stats_dict(), "baseline_m": ev.baseline.stats_dict(),
                   "fusion_counts": dict(ev.fusion_counts), "written": str(out)})
        return
    out_console.print(_per_camera(ev, tab))
    cmp_ = Table(title=escape("Fused CV vs averaging baseline [cm]"), title_justify="left")
    for col in ("", "average", "median", "maximum"):
        cmp_.add_column(col, justify="right")
    for name, st in (("best-camera selection", ev.fused), ("averaging baseline", ev.baseline)):
        cmp_.add_row(name, f"{st.mean * 100:.0f}", f"{st.median * 100:.0f}",
                     f"{st.max * 100:.0f}")
    out_console.print(cmp_)
    c = ev.fusion_counts
    out_console.print(f"frames {c['frames']}: fused {c['fused']}, best camera missing "
                      f"{c['best_camera_missing']}, no candidate {c['no_candidate']}",
                      highlight=False)
    out_console.print(f"written to {out}/ (cameras.csv, fig11_cameras.png)", highlight=False)


def _per_camera(ev: CameraEvaluation, tab: pd.DataFrame) -> Table:
    import pandas as pd

    cams = sorted(ev.calibration.stats["camera"].unique())
    t = Table(title=escape(f"Per-camera accuracy — {ev.configuration}: d_avg ± SD [cm] (n)"),
              title_justify="left")
    for col in ("point", *cams, "candidates", "c_best", "reason"):
        t.add_column(col, justify="right" if col in cams else "left")
    for idx, row in tab.iterrows():
        cells = []
        for cam in cams:
            avg, sd, n = row[f"{cam} d_avg [cm]"], row[f"{cam} SD [cm]"], row[f"{cam} n"]
            cells.append("–" if pd.isna(avg) else f"{avg:.1f} ± {sd:.1f} ({int(n)})")
        t.add_row(str(idx), *cells, str(row["candidates"]), str(row["c_best"]),
                  str(row["reason"]))
    return t
