"""``rtls-eval simulate``: a simulated campaign like the paper's lab."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from rtls_eval.choices import SampleFormat
from rtls_eval.cli._app import app, out_console, progress


@app.command()
def simulate(
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder to write.")] = Path("sample"),
    seed: Annotated[int, typer.Option(help="Random seed.")] = 20240612,
    dwell_s: Annotated[float, typer.Option(min=0.1, help="Time on each static point [s].")] = 30.0,
    fmt: Annotated[SampleFormat, typer.Option(
        "--format", help="mqtt (Pozyx and CV captures), csv or parquet.")] = SampleFormat.mqtt,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress display.")] = False,
) -> None:
    """Write a simulated campaign like the paper's lab (the bundled sample by default)."""
    from rtls_eval.simulate import SimulationSettings, simulate_campaign  # when it runs

    with progress(quiet) as say:
        say("simulating the campaign")
        manifest = simulate_campaign(out, settings=SimulationSettings(seed=seed,
                                                                      dwell_s=dwell_s), fmt=fmt)
    out_console.print(f"wrote {manifest}", highlight=False)
