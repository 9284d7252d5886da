"""``rtls-eval twin fit | simulate | publish | check``: digital twins of the RTLS."""

from __future__ import annotations

import math
import tempfile
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.markup import escape
from rich.table import Table

from rtls_eval.choices import SampleFormat
from rtls_eval.cli._app import (
    EXIT_FAILED,
    JsonOut,
    LogFormat,
    LogFormatOpt,
    LogLevelOpt,
    app,
    checked,
    emit_json,
    err_console,
    out_console,
    print_warnings,
    progress,
    setup_logging,
)
from rtls_eval.cli.mqtt import (
    Broker,
    CaFile,
    CertFile,
    KeyFile,
    Password,
    Username,
    _cfg,
    _speed,
)
from rtls_eval.exceptions import InputError

if TYPE_CHECKING:

    from rtls_eval.results import CampaignResult
    from rtls_eval.twin.document import TwinSet

twin_app = typer.Typer(no_args_is_help=True,
                       help="Digital twins: fitted error processes that look like recordings.")
app.add_typer(twin_app, name="twin")

TwinFile = Annotated[Path, typer.Argument(help="Twin JSON (rtls-eval twin fit).")]
Campaign = Annotated[Path | None, typer.Argument(
    help="Campaign manifest (campaign.toml); default: the bundled sample.")]
TrackOpt = Annotated[Path, typer.Option(
    "--track", help="Ground truth CSV: t_s, x_m, y_m (optional id, tagged).")]
Seed = Annotated[int, typer.Option(help="Random seed.")]
MaxGap = Annotated[float, typer.Option(
    "--max-gap-s", min=0.0, help="Track rows farther apart are a hole, not simulated [s]; "
                                 "inf: the rows are waypoints, interpolate between all.")]
Quiet = Annotated[bool, typer.Option("--quiet", "-q", help="No progress display.")]


def _evaluated(campaign: Path | None, quiet: bool, bootstrap: int) -> CampaignResult:
    from rtls_eval.data import sample_manifest
    from rtls_eval.engine import evaluate  # the library: when a command runs

    with progress(quiet) as say:
        say("evaluating the campaign")
        return evaluate(campaign if campaign is not None else sample_manifest(),
                        bootstrap=bootstrap, progress=say)


@twin_app.command("fit")
def fit(
    campaign: Campaign = None,
    out: Annotated[Path, typer.Option("--out", "-o", help="Twin JSON to write.")]
    = Path("twin.json"),
    seed: Seed = 0,
    quiet: Quiet = False,
    json_out: JsonOut = False,
) -> None:
    """Fit the twin of every static and mobile configuration of a campaign."""
    from rtls_eval.twin.document import fit_twins

    result = _evaluated(campaign, quiet, 0)
    twins = fit_twins(result, seed=seed)
    if not twins.twins:
        raise InputError("no configuration could be twinned: " + "; ".join(
            f"{k}: {v}" for k, v in twins.skipped.items()), path=result.campaign.path)
    twins.save(out)
    if json_out:
        emit_json({"out": str(out), "twins": list(twins.twins), "skipped": dict(twins.skipped)})
        return
    out_console.print(_fit_table(twins))
    for name, why in twins.skipped.items():
        out_console.print(f"  no twin of {escape(name)}: {escape(why)}", highlight=False)
    print_warnings([f"{n}: {w}" for n, t in twins.twins.items() for w in t.warnings])
    out_console.print(f"wrote {out}", highlight=False)


def _fit_table(twins: TwinSet) -> Table:
    t = Table(title="Twins: rate, magnitude model, dependence, bias field, availability",
              title_justify="left")
    for col in ("configuration", "system", "Hz", "n", "magnitude [cm]", "VAR p",
                "tau [slots]", "bias length [m]", "reported", "gap [slots]"):
        t.add_column(col, justify="left" if col in ("configuration", "system",
                                                     "magnitude [cm]") else "right")
    for name, m in twins.twins.items():
        p = m.marginal.params
        model = (f"Gamma({p['shape']:.2f}, {p['scale_m'] * 100:.2f})"
                 if m.marginal.family == "gamma" else m.marginal.family)
        gap = m.availability.mean_gap_slots
        t.add_row(escape(name), m.system, f"{m.rate_hz:.1f}", f"{m.n:,}", model,
                  str(m.dependence.order), f"{m.integrated_time_slots():.1f}",
                  "-" if math.isnan(m.bias.length_m) else f"{m.bias.length_m:.2f}",
                  f"{m.availability.on_fraction:.1%}",
                  "-" if not math.isfinite(gap) else f"{gap:.2f}")
    return t


@twin_app.command("simulate")
def simulate(
    twin: TwinFile,
    track: TrackOpt,
    configuration: Annotated[str, typer.Option(help="Configuration whose twin to use.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="positions .csv or .parquet")]
    = Path("positions.csv"),
    seed: Seed = 0,
    max_gap_s: MaxGap = 5.0,
    json_out: JsonOut = False,
) -> None:
    """Positions the system would report for a ground-truth track (canonical columns)."""
    import pandas as pd

    from rtls_eval.io.track import read_track
    from rtls_eval.output.convert import POSITION_SUFFIXES, write_positions
    from rtls_eval.twin.document import TwinSet
    from rtls_eval.twin.scene import simulate_people

    if out.suffix.lower() not in POSITION_SUFFIXES:
        raise InputError("output must end in .parquet or .csv", path=out, field="--out")
    twins = TwinSet.load(twin)
    tw = twins[configuration]
    tr = read_track(track)
    sims, notes = simulate_people(twins, [configuration], tr, seed=seed, max_gap_s=max_gap_s)
    if not sims:
        raise InputError(f"no id of the track is tagged: a {tw.system} twin reports tagged "
                         "people only", path=track, field="tagged")
    df = pd.concat([s.positions for s in sims], ignore_index=True).sort_values(
        "t_s", kind="stable").reset_index(drop=True)
    write_positions(df, out)
    counts = {k: sum(s.counts[k] for s in sims) for k in sims[0].counts}
    if json_out:
        emit_json({"out": str(out), "configuration": configuration, "counts": counts,
                   "warnings": notes})
        return
    out_console.print(
        f"{configuration}: {counts['slots']:,} update slots at {tw.rate_hz:.2f} Hz, "
        f"{counts['reported']:,} reported, {counts['dropped']:,} dropped, "
        f"{counts['blind']:,} in blind regions", highlight=False)
    print_warnings(notes)
    out_console.print(f"wrote {len(df):,} positions to {out}", highlight=False)


@twin_app.command("publish")
def publish(
    twin: TwinFile,
    track: TrackOpt,
    configuration: Annotated[list[str], typer.Option(
        "--configuration", help="Twin to publish (repeatable: a UWB and a CV one).")],
    broker: Broker = "127.0.0.1:1883",
    speed: Annotated[str, typer.Option(callback=checked(_speed),
        help="Time scale of the track's timing, or 'max'.")] = "1.0",
    topic_prefix: Annotated[str, typer.Option(help="Prefix added to every topic.")] = "",
    seed: Seed = 0,
    max_gap_s: MaxGap = 5.0,
    username: Username = None, password: Password = None, cafile: CaFile = None,
    cert: CertFile = None, key: KeyFile = None,
    log_level: LogLevelOpt = None, log_format: LogFormatOpt = LogFormat.text,
) -> None:
    """Publish Pozyx / CV MQTT messages of a synthetic RTLS, in real time or as fast as
    the broker acknowledges."""
    from rtls_eval.io.captures import write_capture
    from rtls_eval.io.track import read_track
    from rtls_eval.live import mqtt
    from rtls_eval.twin.document import TwinSet
    from rtls_eval.twin.scene import capture_lines, simulate_people

    setup_logging(log_level, log_format)
    cfg = _cfg(broker, username, password, cafile, cert, key)
    twins = TwinSet.load(twin)
    for name in configuration:
        twins[name]  # an unknown configuration: before simulating
    tr = read_track(track)
    sims, notes = simulate_people(twins, configuration, tr, seed=seed, max_gap_s=max_gap_s)
    print_warnings(notes)
    with tempfile.TemporaryDirectory(prefix="rtls-eval-twin-") as tmp:
        cap = Path(tmp) / "twin.jsonl"
        write_capture(cap, capture_lines(sims))
        st = mqtt.replay(cap, cfg, speed=mqtt.parse_speed(speed), topic_prefix=topic_prefix)
    span = float(tr["t_s"].max() - tr["t_s"].min())
    out_console.print(f"published {st.messages:,} messages ({span:,.1f} s of track) in "
                      f"{st.seconds:,.1f} s to {cfg.describe()}", highlight=False)


@twin_app.command("check")
def check(
    campaign: Campaign = None,
    replicates: Annotated[int, typer.Option(min=1, help="Simulations per configuration.")]
    = 20,
    fmt: Annotated[SampleFormat, typer.Option("--format", help="How the simulated campaign "
                                                              "stores positions.")]
    = SampleFormat.mqtt,
    seed: Seed = 0,
    quiet: Quiet = False,
    json_out: JsonOut = False,
) -> None:
    """Validate the twins of a campaign: fit, simulate its ground truth as a campaign,
    evaluate that, and check it against the recording (exit 1 if a check fails)."""
    from rtls_eval.engine import evaluate
    from rtls_eval.simulate import simulate_campaign
    from rtls_eval.twin.document import fit_twins
    from rtls_eval.twin.validate import round_trip

    with warnings.catch_warnings(record=True) as caught:  # said as warnings, not Python's
        warnings.simplefilter("always")
        result = _evaluated(campaign, quiet, 1000)
        twins = fit_twins(result, seed=seed)
        with tempfile.TemporaryDirectory(prefix="rtls-eval-twin-") as tmp:
            manifest = simulate_campaign(Path(tmp) / "twin", twins=twins, layout=result,
                                         fmt=fmt.value, seed=seed)
            with progress(quiet) as say:
                say("evaluating the simulated campaign")
                sim = evaluate(manifest, bootstrap=0)
        checks = round_trip(result, sim, twins.twins, replicates=replicates,
                            seed=seed)
    if not json_out:
        print_warnings(list(dict.fromkeys(str(w.message) for w in caught)))
    failed = [c for c in checks if not c.passed]
    if json_out:
        emit_json({"checks": [c.to_dict() for c in checks], "failed": len(failed)})
    else:
        t = Table(title=f"Twin round trip ({replicates} simulations of the recorded ground "
                        "truth per configuration)", title_justify="left")
        for col in ("configuration", "checks", "passed", "failed"):
            t.add_column(col)
        for name in dict.fromkeys(c.configuration for c in checks):
            mine = [c for c in checks if c.configuration == name]
            bad = [c.check for c in mine if not c.passed]
            t.add_row(escape(name), str(len(mine)), str(len(mine) - len(bad)),
                      escape(", ".join(bad)) or "-")
        out_console.print(t)
        for c in failed:
            err_console.print(f"  failed {escape(c.configuration)} {escape(c.check)}: "
                              f"recorded {c.recorded:.4g}, simulated {c.simulated:.4g}, band "
                              f"[{c.low:.4g}, {c.high:.4g}] ({escape(c.rule)})",
                              highlight=False)
    if failed:
        raise typer.Exit(EXIT_FAILED)
