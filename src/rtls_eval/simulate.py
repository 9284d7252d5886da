"""Synthetic campaigns from error models: the bundled sample and digital-twin use.

:func:`simulate_campaign` writes a campaign that looks like the paper's lab: the 11 GT
points of :mod:`rtls_eval.site`, static UWB (tripod; tag on a human) at 50 Hz, CV at 25 Hz
with detection dropouts, a walk GT1 -> GT11 -> GT1 at about 1 m/s, and a manifest.

Each configuration's error magnitudes are an iid sample of its generating model (paper
Table 4 by default), *reordered* so that the recording has per-point bias and temporal
correlation: magnitudes are assigned in the rank order of a latent Gaussian process
(per-point level + AR(1) in time), directions follow a per-point mean direction plus an
AR(1) wander. Reordering keeps the set of magnitudes an exact iid draw of the model while
making the data look like a recording rather than white noise.

The CV-UWB deltas are shaped too: in the static case the UWB cloud at each point is
rotated (which keeps every magnitude) so that the distance between the per-point mean
positions follows stratified quantiles of the static-delta model; in the mobile case the
angle between simultaneous CV and UWB errors is chosen so that their distance follows the
mobile-delta model where the triangle inequality allows.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import orjson
import pandas as pd

from rtls_eval.choices import SampleFormat
from rtls_eval.engine import evaluate_cameras
from rtls_eval.exceptions import InputError
from rtls_eval.fileio import staged_entries
from rtls_eval.io import cv, pozyx
from rtls_eval.io.captures import capture_line, write_capture
from rtls_eval.models.error_model import ErrorModel
from rtls_eval.schema import CV_FRAME_PERIOD_S
from rtls_eval.site import derive_layout
from rtls_eval.twin.scene import simulate_twin_campaign

if TYPE_CHECKING:
    from rtls_eval.campaign import Campaign
    from rtls_eval.results import CampaignResult
    from rtls_eval.twin.document import TwinSet

#: Paper Table 4 (alpha, beta [cm]) by sample-campaign configuration name.
PAPER_TABLE4_CM: Mapping[str, tuple[float, float]] = {
    "CV static": (8.88, 1.45),
    "UWB (tripod)": (2.44, 4.93),
    "UWB (human)": (2.20, 8.80),
    "CV mobile": (2.13, 14.58),
    "UWB mobile": (2.46, 10.34),
    "static case": (3.01, 5.53),
    "mobile case": (3.42, 11.97),
}


def paper_models() -> dict[str, ErrorModel]:
    """The paper's Table 4 Gamma models as :class:`ErrorModel` objects (scale in metres)."""
    return {
        name: ErrorModel.gamma(a, b / 100.0, name=name,
                               provenance={"source": "Valiollahi et al., IEEE Access 2024",
                                           "table": "4"})
        for name, (a, b) in PAPER_TABLE4_CM.items()
    }


@dataclass(frozen=True)
class SimulationSettings:
    """Knobs of :func:`simulate_campaign` (defaults give the bundled sample).

    Attributes
    ----------
    seed
        Seed of the generator.
    t0_s
        Start time (UNIX epoch) [s].
    dwell_s
        Time standing on each GT point [s] (the paper: about 120 s).
    transit_s
        Time moving between points in static sessions [s] (samples outside windows).
    uwb_rate_hz, cv_rate_hz
        Update rates [Hz] (paper: 50 and 25).
    uwb_loss
        Fraction of UWB updates lost.
    cv_detect
        Long-run fraction of CV frames with a detection; dropouts come in bursts.
    speed_m_s
        Mean walking speed [m/s].
    rho_point
        Weight of the per-point level in the latent process (0: no per-point bias).
    phi_s
        Time constant of the temporal correlation [s].
    """

    seed: int = 20240612
    t0_s: float = 1734501000.0
    dwell_s: float = 30.0
    transit_s: float = 8.0
    uwb_rate_hz: float = 50.0
    cv_rate_hz: float = 1.0 / CV_FRAME_PERIOD_S
    uwb_loss: float = 0.03
    cv_detect: float = 0.8
    speed_m_s: float = 1.0
    rho_point: float = 0.5
    phi_s: float = 0.5


def ar1(n: int, rate_hz: float, tau_s: float, rng: np.random.Generator) -> np.ndarray:
    """Unit-variance AR(1) series of ``n`` samples with time constant ``tau_s`` [s]."""
    phi = float(np.exp(-1.0 / (rate_hz * tau_s)))
    e = rng.standard_normal(n) * np.sqrt(1.0 - phi * phi)
    e[0] = rng.standard_normal()
    from scipy import signal  # imported where used (scipy.signal takes 0.1 s)

    return np.asarray(signal.lfilter([1.0], [1.0, -phi], e))


def assign_by_rank(values: np.ndarray, latent: np.ndarray) -> np.ndarray:
    """Reorder ``values`` so that their ranks follow the ranks of ``latent``."""
    out = np.empty_like(values)
    out[np.argsort(latent, kind="stable")] = np.sort(values)
    return out


def _bursty_mask(n: int, p_on: float, mean_off: int, rng: np.random.Generator) -> np.ndarray:
    """Two-state Markov on/off mask with long-run on fraction ``p_on`` and mean off run."""
    q_on = 1.0 / mean_off  # off -> on
    p_off = q_on * (1.0 - p_on) / p_on  # on -> off
    u = rng.random(n)
    mask = np.empty(n, dtype=bool)
    state = True
    # Two-state chain: vectorised through run lengths.
    runs_on = rng.geometric(p_off, size=n // 2 + 2)
    runs_off = rng.geometric(q_on, size=n // 2 + 2)
    del u
    pos = 0
    k = 0
    while pos < n:  # loop over runs (few), not samples
        length = int(runs_on[k] if state else runs_off[k])
        mask[pos:pos + length] = state
        pos += length
        if not state:
            k += 1
        state = not state
    return mask


def static_session(
    model: ErrorModel, gt_xy: np.ndarray, t_start: float, s: SimulationSettings, rate_hz: float,
    rng: np.random.Generator, *, dir_spread: float, keep: float, bursty: bool,
) -> tuple[pd.DataFrame, pd.DataFrame, np.ndarray]:
    """Samples of one static session over all points.

    Returns
    -------
    (samples, windows, point_index)
        ``t_s, x_m, y_m`` of every kept sample (including those in transit, which fall
        outside the windows), the windows, and each in-window sample's point index
        (-1 in transit).
    """
    p = gt_xy.shape[0]
    n_dwell = round(s.dwell_s * rate_hz)
    n_tr = round(s.transit_s * rate_hz)
    dt = 1.0 / rate_hz
    # Dwell samples: magnitudes from the model, reordered by a latent process.
    n = p * n_dwell
    level = np.repeat(rng.standard_normal(p), n_dwell)
    latent = s.rho_point * level + np.sqrt(1 - s.rho_point**2) * ar1(n, rate_hz, s.phi_s, rng)
    r = assign_by_rank(model.sample(n, rng), latent)
    mean_dir = np.repeat(rng.uniform(0, 2 * np.pi, p), n_dwell)
    th = mean_dir + dir_spread * ar1(n, rate_hz, 2 * s.phi_s, rng)
    pidx = np.repeat(np.arange(p), n_dwell)
    ex = gt_xy[pidx, 0] + r * np.cos(th)
    ey = gt_xy[pidx, 1] + r * np.sin(th)
    period = s.dwell_s + s.transit_s
    t_dwell = (t_start + pidx * period + np.tile(np.arange(n_dwell) * dt, p)
               + rng.uniform(0, 0.2 * dt, n))
    # Transit samples between consecutive points (outside every window).
    tt, tx, ty = [], [], []
    for k in range(p - 1):  # loop over points
        f = (np.arange(n_tr) + 0.5) / n_tr
        tt.append(t_start + k * period + s.dwell_s + f * s.transit_s)
        tx.append(gt_xy[k, 0] + f * (gt_xy[k + 1, 0] - gt_xy[k, 0])
                  + rng.normal(0, 0.1, n_tr))
        ty.append(gt_xy[k, 1] + f * (gt_xy[k + 1, 1] - gt_xy[k, 1])
                  + rng.normal(0, 0.1, n_tr))
    t_all = np.concatenate([t_dwell, *tt])
    x_all = np.concatenate([ex, *tx])
    y_all = np.concatenate([ey, *ty])
    pidx_all = np.concatenate([pidx, np.full(sum(map(len, tt)), -1)])
    order = np.argsort(t_all, kind="stable")
    t_all, x_all, y_all, pidx_all = t_all[order], x_all[order], y_all[order], pidx_all[order]
    if bursty:
        km = _bursty_mask(t_all.size, keep, 6, rng)
    else:
        km = rng.random(t_all.size) < keep
    windows = pd.DataFrame({
        "t_start_s": t_start + np.arange(p) * period - 0.5 * dt,
        "t_end_s": t_start + np.arange(p) * period + s.dwell_s,
    })
    df = pd.DataFrame({"t_s": t_all[km], "x_m": x_all[km], "y_m": y_all[km]})
    return df, windows, pidx_all[km]


def rotate_to_delta(
    uwb: pd.DataFrame, uwb_pidx: np.ndarray, cv: pd.DataFrame, cv_pidx: np.ndarray,
    gt_xy: np.ndarray, model: ErrorModel, rng: np.random.Generator,
) -> None:
    """Rotate each point's UWB cloud about its GT point so that the static delta (distance
    of per-point means) follows stratified quantiles of ``model``. In place."""
    p = gt_xy.shape[0]
    mu = np.zeros((p, 2))
    mc = np.zeros((p, 2))
    for k in range(p):  # loop over points
        su, sc = uwb_pidx == k, cv_pidx == k
        mu[k] = uwb.loc[su, ["x_m", "y_m"]].mean().to_numpy() - gt_xy[k]
        mc[k] = cv.loc[sc, ["x_m", "y_m"]].mean().to_numpy() - gt_xy[k]
    target = model.ppf((np.arange(p) + 0.5) / p)
    cap = np.hypot(*mu.T) + np.hypot(*mc.T)
    d = np.empty(p)
    d[np.argsort(cap)] = target  # largest deltas where they are reachable
    for k in range(p):
        a, b = np.hypot(*mc[k]), np.hypot(*mu[k])
        cosg = np.clip((a * a + b * b - d[k] ** 2) / (2 * a * b), -1.0, 1.0)
        g = np.arccos(cosg) * (1 if rng.random() < 0.5 else -1)
        want = np.arctan2(mc[k, 1], mc[k, 0]) + g
        w = want - np.arctan2(mu[k, 1], mu[k, 0])
        su = uwb_pidx == k
        ex = uwb.loc[su, "x_m"].to_numpy() - gt_xy[k, 0]
        ey = uwb.loc[su, "y_m"].to_numpy() - gt_xy[k, 1]
        c, sn = np.cos(w), np.sin(w)
        uwb.loc[su, "x_m"] = gt_xy[k, 0] + c * ex - sn * ey
        uwb.loc[su, "y_m"] = gt_xy[k, 1] + sn * ex + c * ey


def walk_route(
    gt: pd.DataFrame, t_start: float, s: SimulationSettings, rng: np.random.Generator
) -> pd.DataFrame:
    """Passage times of a walk GT1 -> GT11 -> GT1 at about ``speed_m_s``."""
    names = list(gt["point"])
    order = names + names[-2::-1]
    xy = gt.set_index("point").loc[order, ["x_m", "y_m"]].to_numpy()
    seg = np.hypot(*np.diff(xy, axis=0).T)
    speed = s.speed_m_s * rng.uniform(0.9, 1.1, seg.size)
    t = t_start + np.concatenate([[0.0], np.cumsum(seg / speed)])
    return pd.DataFrame({"point": order, "t_s": t})


def mobile_session(
    route: pd.DataFrame, gt: pd.DataFrame, models: Mapping[str, ErrorModel],
    s: SimulationSettings, rng: np.random.Generator,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """UWB and CV samples of the walk, with CV-UWB deltas shaped by the delta model."""
    rate = s.uwb_rate_hz
    t0, t1 = float(route["t_s"].iloc[0]), float(route["t_s"].iloc[-1])
    n = int((t1 - t0) * rate) + 1
    t = t0 + np.arange(n) / rate
    xy = gt.set_index("point").loc[list(route["point"]), ["x_m", "y_m"]].to_numpy()
    gx = np.interp(t, route["t_s"], xy[:, 0])
    gy = np.interp(t, route["t_s"], xy[:, 1])
    zu = ar1(n, rate, s.phi_s, rng)
    zc = ar1(n, rate, s.phi_s, rng)
    zd = 0.6 * zu + 0.6 * zc + np.sqrt(0.28) * ar1(n, rate, s.phi_s, rng)
    ru = assign_by_rank(models["UWB mobile"].sample(n, rng), zu)
    rc = assign_by_rank(models["CV mobile"].sample(n, rng), zc)
    rd = assign_by_rank(models["mobile case"].sample(n, rng), zd)
    thu = rng.uniform(0, 2 * np.pi) + 0.6 * np.cumsum(rng.standard_normal(n)) / np.sqrt(rate)
    cosg = np.clip((rc**2 + ru**2 - rd**2) / (2 * rc * ru), -1.0, 1.0)
    sign = np.where(ar1(n, rate, 3.0, rng) >= 0, 1.0, -1.0)
    thc = thu + sign * np.arccos(cosg)
    step = max(1, round(rate / s.cv_rate_hz))
    frames = np.arange(0, n, step)
    fr = frames[_bursty_mask(frames.size, s.cv_detect, 5, rng)]
    keep_u = rng.random(n) >= s.uwb_loss
    uwb = pd.DataFrame({"t_s": t[keep_u], "x_m": gx[keep_u] + ru[keep_u] * np.cos(thu[keep_u]),
                        "y_m": gy[keep_u] + ru[keep_u] * np.sin(thu[keep_u])})
    cv = pd.DataFrame({"t_s": t[fr], "x_m": gx[fr] + rc[fr] * np.cos(thc[fr]),
                       "y_m": gy[fr] + rc[fr] * np.sin(thc[fr])})
    return uwb, cv


def pair_scene(models: Mapping[str, ErrorModel], t0: float, s: SimulationSettings,
               rng: np.random.Generator, duration_s: float = 20.0
               ) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """Two people walking side by side (1.2 m apart, 0.8 m/s along y at x = 7.0 and 8.2);
    only A carries a UWB tag. Returns the people per CV frame (``t, person, x, y``), A's
    UWB samples, and the CV detections of both (5 % missed, a false positive about every
    2 s, tracks 41 and 42 with one identity switch halfway)."""
    frame = 1.0 / s.cv_rate_hz
    tf = t0 + np.arange(int(duration_s / frame)) * frame
    y = 4.0 + 0.8 * (tf - t0)
    people = pd.concat([pd.DataFrame({"t": tf, "person": p, "x": x, "y": y})
                        for p, x in (("A", 7.0), ("B", 8.2))], ignore_index=True)
    people = people.sort_values(["t", "person"], kind="stable").reset_index(drop=True)
    tu = t0 + np.arange(int(duration_s * s.uwb_rate_hz)) / s.uwb_rate_hz
    ru = assign_by_rank(models["UWB mobile"].sample(tu.size, rng),
                        ar1(tu.size, s.uwb_rate_hz, s.phi_s, rng))
    th = rng.uniform(0, 2 * np.pi, tu.size)
    uwb = pd.DataFrame({"t_s": tu, "x_m": 7.0 + ru * np.cos(th),
                        "y_m": 4.0 + 0.8 * (tu - t0) + ru * np.sin(th)})
    rc = models["CV mobile"].sample(len(people), rng)
    thc = rng.uniform(0, 2 * np.pi, len(people))
    seen = rng.random(len(people)) >= 0.05
    half = people["t"].to_numpy() >= t0 + duration_s / 2
    track = np.where(people["person"] == "A", np.where(half, "43", "41"), "42")
    det = pd.DataFrame({"t_s": people["t"], "x_m": people["x"] + rc * np.cos(thc),
                        "y_m": people["y"] + rc * np.sin(thc), "track": track})[seen]
    fp_t = tf[rng.random(tf.size) < frame / 2.0]
    fps = pd.DataFrame({"t_s": fp_t, "x_m": rng.uniform(5.0, 10.0, fp_t.size),
                        "y_m": rng.uniform(3.5, 15.0, fp_t.size), "track": "90"})
    det = pd.concat([det, fps], ignore_index=True).sort_values("t_s", kind="stable")
    return people, uwb, det.reset_index(drop=True)


_CAMERA_BY_POINT = {"GT1": "cam2", "GT2": "cam2", "GT3": "cam1", "GT4": "cam1",
                    "GT5": "cam1", "GT6": "cam1"}

#: Cameras other than the best one that see a GT point in the static session:
#: (camera, point) -> (error scale relative to the best camera's model, bias [m],
#: detection rate). Camera 2 cannot see GT5-GT8 (behind the production line) and only
#: camera 3 sees GT11 (right below it). Camera 1 at GT7/GT8 makes short "lucky detections":
#: about as accurate as camera 3 but rare, which Algorithm 1's second condition handles.
EXTRA_CAMERAS: dict[tuple[str, str], tuple[float, float, float]] = {
    ("cam1", "GT1"): (2.5, 0.10, 0.6), ("cam1", "GT2"): (2.5, 0.08, 0.6),
    ("cam2", "GT3"): (3.0, 0.12, 0.6), ("cam2", "GT4"): (3.0, 0.15, 0.6),
    ("cam3", "GT5"): (3.0, 0.20, 0.5), ("cam3", "GT6"): (2.8, 0.15, 0.5),
    ("cam1", "GT7"): (0.9, 0.0, 0.04), ("cam1", "GT8"): (0.95, 0.0, 0.04),
    ("cam2", "GT9"): (3.5, 0.25, 0.5), ("cam2", "GT10"): (4.0, 0.30, 0.5),
    ("cam3", "GT1"): (6.0, 0.9, 0.4), ("cam3", "GT2"): (6.0, 0.8, 0.4),
    ("cam3", "GT3"): (5.0, 0.6, 0.4), ("cam3", "GT4"): (5.0, 0.5, 0.4),
    ("cam1", "GT9"): (5.0, 0.6, 0.3), ("cam1", "GT10"): (6.0, 0.8, 0.3),
}

#: Confidence regions of the sample (site metres): every aisle point is in the regions of
#: two cameras (the paper's layout), GT11 only in camera 3's.
SAMPLE_REGIONS: tuple[dict[str, object], ...] = (
    {"camera": "cam1", "polygon": [[5.0, 3.5], [10.8, 3.5], [10.8, 15.0], [5.0, 15.0]]},
    {"camera": "cam2", "polygon": [[5.0, 3.5], [10.8, 3.5], [10.8, 6.8], [5.0, 6.8]]},
    {"camera": "cam2", "polygon": [[9.0, 15.2], [10.8, 15.2], [10.8, 19.0], [9.0, 19.0]]},
    {"camera": "cam3", "polygon": [[9.0, 7.2], [10.8, 7.2], [10.8, 21.0], [9.0, 21.0]]},
)


def extra_camera_detections(
    model: ErrorModel, gt: pd.DataFrame, t_start: float, s: SimulationSettings,
    rng: np.random.Generator,
) -> pd.DataFrame:
    """Detections of the cameras that are not the best at a point (static session)."""
    names = list(gt["point"])
    xy = gt[["x_m", "y_m"]].to_numpy()
    n = round(s.dwell_s * s.cv_rate_hz)
    dt = 1.0 / s.cv_rate_hz
    period = s.dwell_s + s.transit_s
    parts = []
    for (cam, point), (scale, bias, keep) in EXTRA_CAMERAS.items():  # loop over pairs
        k = names.index(point)
        r = assign_by_rank(model.sample(n, rng) * scale, ar1(n, s.cv_rate_hz, s.phi_s, rng))
        th = rng.uniform(0, 2 * np.pi) + 0.5 * ar1(n, s.cv_rate_hz, 2 * s.phi_s, rng)
        psi = rng.uniform(0, 2 * np.pi)
        x = xy[k, 0] + r * np.cos(th) + bias * np.cos(psi)
        y = xy[k, 1] + r * np.sin(th) + bias * np.sin(psi)
        t = t_start + k * period + np.arange(n) * dt + rng.uniform(0, 0.2 * dt, n)
        m = _bursty_mask(n, keep, 50 if keep < 0.1 else 6, rng)
        parts.append(pd.DataFrame({"t_s": t[m], "x_m": x[m], "y_m": y[m], "camera": cam}))
    return pd.concat(parts, ignore_index=True)

#: The sources of the manifest when the positions are CSV or Parquet tables.
TABLE_SOURCES = """\
[sources.uwb_tripod]
system = "uwb"
format = "{fmt}"
path = "uwb_static_tripod.{ext}"
columns = {{ t_s = "timestamp", id = "tag", x_m = "x", y_m = "y", z_m = "z" }}
length_unit = "mm"

[sources.uwb_human]
system = "uwb"
format = "{fmt}"
path = "uwb_static_human.{ext}"
columns = {{ t_s = "timestamp", id = "tag", x_m = "x", y_m = "y", z_m = "z" }}
length_unit = "mm"

[sources.cv_static]
system = "cv"
format = "{fmt}"
path = "cv_static.{ext}"
cameras = "cameras.json"       # best-camera fusion (rtls-eval cameras calibrate)
[sources.cv_static.columns]
t_s = "t"
id = "track"
x_m = "x"
y_m = "y"
camera = "camera"
quality = "confidence"

[sources.uwb_walk]
system = "uwb"
format = "{fmt}"
path = "uwb_mobile.{ext}"
columns = {{ t_s = "timestamp", id = "tag", x_m = "x", y_m = "y", z_m = "z" }}
length_unit = "mm"

[sources.cv_walk]
system = "cv"
format = "{fmt}"
path = "cv_mobile.{ext}"
[sources.cv_walk.columns]
t_s = "t"
id = "track"
x_m = "x"
y_m = "y"
camera = "camera"
quality = "confidence"

[sources.uwb_pair]
system = "uwb"
format = "{fmt}"
path = "uwb_pair.{ext}"
columns = {{ t_s = "timestamp", id = "tag", x_m = "x", y_m = "y", z_m = "z" }}
length_unit = "mm"

[sources.cv_pair]
system = "cv"
format = "{fmt}"
path = "cv_pair.{ext}"
[sources.cv_pair.columns]
t_s = "t"
id = "track"
x_m = "x"
y_m = "y"
camera = "camera"
quality = "confidence"

"""

#: The sources of the manifest when the positions are MQTT captures (the default).
MQTT_SOURCES = """\
[sources.uwb_tripod]
system = "uwb"
format = "pozyx-mqtt"          # Pozyx position messages (topic tags), mm
path = "uwb_static_tripod.jsonl.gz"
tags = ["27197"]

[sources.uwb_human]
system = "uwb"
format = "pozyx-mqtt"
path = "uwb_static_human.jsonl.gz"
tags = ["27196"]

[sources.cv_static]
system = "cv"
format = "cv-mqtt"             # CV detections (topics cv/<camera>/detections), m
path = "cv_static.jsonl.gz"
calibration = "cameras.json"   # best-camera fusion (rtls-eval cameras calibrate)

[sources.uwb_walk]
system = "uwb"
format = "pozyx-mqtt"
path = "uwb_mobile.jsonl.gz"
tags = ["27196"]

[sources.cv_walk]
system = "cv"
format = "cv-mqtt"
path = "cv_mobile.jsonl.gz"

[sources.uwb_pair]
system = "uwb"
format = "pozyx-mqtt"
path = "uwb_pair.jsonl.gz"

[sources.cv_pair]
system = "cv"
format = "cv-mqtt"
path = "cv_pair.jsonl.gz"

"""

MANIFEST = """\
# Sample campaign generated by `rtls-eval simulate` (seed {seed}). It mimics the
# AAU 5G Smart Production Lab of Valiollahi et al. (IEEE Access 2024): GT points from
# the paper's Table 2, error magnitudes drawn from the paper's Table 4 Gamma models.
[campaign]
name = "AAU 5G Smart Production Lab (simulated sample)"

[ground_truth]
points = "gt_points.csv"

{sources}[cameras]
declared = ["cam1", "cam2", "cam3"]
{regions}

[[static]]
name = "CV static"
label = "CV"
source = "cv_static"
windows = "static_windows_human.csv"

[[static]]
name = "UWB (tripod)"
source = "uwb_tripod"
windows = "static_windows_tripod.csv"

[[static]]
name = "UWB (human)"
source = "uwb_human"
windows = "static_windows_human.csv"

[[mobile]]
name = "CV mobile"
label = "CV"
source = "cv_walk"
route = "route.csv"

[[mobile]]
name = "UWB mobile"
label = "UWB"
source = "uwb_walk"
route = "route.csv"

# Two people walk side by side, only A carries a tag: the tag against A's trajectory
# (a reference with an id column), and a CV detector against both people (CLEAR-MOD).
[[mobile]]
name = "UWB tagged person"
label = "UWB (A)"
source = "uwb_pair"
match = {{ 27198 = "A" }}
[mobile.reference]
path = "people.csv"
columns = {{ t_s = "t", id = "person", x_m = "x", y_m = "y" }}

[[detection]]
name = "CV detector"
label = "CV (2 people)"
source = "cv_pair"
truth = {{ path = "people.csv", columns = {{ t_s = "t", id = "person", x_m = "x", y_m = "y" }} }}
gate_m = 1.0                   # the people walk 1.2 m apart; CV errors reach ~1 m

[[delta]]
name = "static case"
a = "CV static"
b = "UWB (human)"

[[delta]]
name = "mobile case"
a = "CV mobile"
b = "UWB mobile"
max_gap_s = 0.5

# Table 6 from the paper's four configurations (not the two-person scene).
[safety]
static = "UWB (human)"
mobile = "UWB mobile"
static_delta = "static case"
mobile_delta = "mobile case"
"""


def simulate_campaign(
    out_dir: str | Path,
    *,
    settings: SimulationSettings | None = None,
    models: Mapping[str, ErrorModel] | None = None,
    fmt: str | SampleFormat = "mqtt",
    twins: TwinSet | None = None,
    layout: CampaignResult | Campaign | str | Path | None = None,
    seed: int | None = None,
    configurations: Sequence[str] | None = None,
    twin_of: Mapping[str, str] | None = None,
) -> Path:
    """Write a simulated campaign (data files and ``campaign.toml``) into ``out_dir``: the
    one campaign simulator, of the paper's error models or of digital twins.

    Without ``twins``, the paper's lab (the bundled sample's layout, its people and sensors
    generated from ``models``); with ``twins``, each twinned configuration's simulation of
    ``layout``'s ground truth (:func:`rtls_eval.twin.scene.simulate_twin_campaign`).

    Parameters
    ----------
    out_dir
        Folder to write (staged: a failure leaves no partial campaign).
    settings
        Simulation knobs of the paper-model campaign; defaults give the bundled sample.
    models
        Generating models by configuration name (default: :func:`paper_models`).
    fmt
        "mqtt" (the default: Pozyx and CV MQTT captures, gzip-compressed rtls-eval JSONL,
        as the paper's lab records them), "csv" or "parquet" for the position files. The
        three give the same positions, hence the same tables.
    twins
        Digital twins (:class:`rtls_eval.twin.document.TwinSet`) to simulate instead of
        the paper's models.
    layout
        With ``twins``: an evaluated campaign (its recorded ground truth) or a manifest
        read as a layout.
    seed
        Seed (default: ``settings.seed`` for the paper models, 0 for twins).
    configurations, twin_of
        With ``twins``: the configurations to simulate and the twin of each (see
        :func:`rtls_eval.twin.scene.simulate_twin_campaign`).

    Returns
    -------
    pathlib.Path
        The manifest written.

    Raises
    ------
    InputError
        ``twins`` without ``layout`` (or with the paper models' ``settings``/``models``),
        or ``layout``/``configurations``/``twin_of`` without ``twins``.
    """
    if twins is not None:
        if layout is None:
            raise InputError("a twin campaign needs the layout it simulates (an evaluated "
                             "campaign or a manifest)", field="layout")
        if settings is not None or models is not None:
            raise InputError("choose one: the paper models (settings, models) or twins",
                             field="twins")
        return simulate_twin_campaign(twins, layout, out_dir, fmt=str(fmt),
                                      seed=0 if seed is None else seed,
                                      configurations=configurations, twin_of=twin_of)
    if layout is not None or configurations is not None or twin_of is not None:
        raise InputError("layout, configurations and twin_of choose what twins simulate; "
                         "give twins too", field="twins")
    s = settings or SimulationSettings()
    if seed is not None:
        s = replace(s, seed=seed)
    final = Path(out_dir)
    with staged_entries(final, last="campaign.toml") as tmp:
        _simulate(tmp, settings=s, fmt=fmt, models=models)
    return final / "campaign.toml"


def _simulate(
    out_dir: str | Path,
    *,
    settings: SimulationSettings | None = None,
    models: Mapping[str, ErrorModel] | None = None,
    fmt: str | SampleFormat = "mqtt",
) -> Path:
    s = settings or SimulationSettings()
    m = dict(paper_models())
    if models:
        m.update(models)
    rng = np.random.default_rng(s.seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    gt = derive_layout().points
    gt_xy = gt[["x_m", "y_m"]].to_numpy()
    names = np.asarray(gt["point"], dtype=object)
    gt.round(4).to_csv(out / "gt_points.csv", index=False)
    period = s.dwell_s + s.transit_s
    t_trip = s.t0_s
    t_hum = t_trip + len(gt) * period + 600.0
    t_walk = t_hum + len(gt) * period + 300.0

    trip, w_trip, _ = static_session(m["UWB (tripod)"], gt_xy, t_trip, s, s.uwb_rate_hz, rng,
                                     dir_spread=0.5, keep=1 - s.uwb_loss, bursty=False)
    hum, w_hum, hp = static_session(m["UWB (human)"], gt_xy, t_hum, s, s.uwb_rate_hz, rng,
                                    dir_spread=0.7, keep=1 - s.uwb_loss, bursty=False)
    cv, _, cp = static_session(m["CV static"], gt_xy, t_hum, s, s.cv_rate_hz, rng,
                               dir_spread=0.4, keep=s.cv_detect, bursty=True)
    rotate_to_delta(hum, hp, cv, cp, gt_xy, m["static case"], rng)
    for w in (w_trip, w_hum):
        w.insert(0, "point", names)
        w.round(3).to_csv(out / f"static_windows_{'tripod' if w is w_trip else 'human'}.csv",
                          index=False)
    route = walk_route(gt, t_walk, s, rng)
    route.round(3).to_csv(out / "route.csv", index=False)
    wu, wc = mobile_session(route, gt, m, s, rng)

    try:
        fmt = SampleFormat(fmt).value
    except ValueError:
        raise InputError(f"unknown format {fmt!r}; allowed: "
                         f"{', '.join(f.value for f in SampleFormat)}", field="format") from None
    ext = {"parquet": "parquet", "csv": "csv", "mqtt": "jsonl.gz"}[fmt]
    # Receive times and failed updates of the captures: their own stream, so that the
    # positions are the same whatever the format.
    mq = np.random.default_rng([s.seed, 11])

    def write_uwb(df: pd.DataFrame, name: str, tag: str, z_mm: int) -> None:
        o = pd.DataFrame({
            "timestamp": df["t_s"].round(3), "tag": tag,
            "x": np.rint(df["x_m"] * 1000).astype("int64"),
            "y": np.rint(df["y_m"] * 1000).astype("int64"),
            "z": z_mm + rng.integers(-40, 41, len(df)),
        })
        if fmt == "mqtt":
            write_capture(out / f"{name}.{ext}", pozyx_messages(o, mq))
        else:
            _write(o, out / f"{name}.{ext}")

    def write_cv(df: pd.DataFrame, pidx: np.ndarray | None, name: str,
                 extra: pd.DataFrame | None = None) -> None:
        if pidx is not None:
            cam = np.array([_CAMERA_BY_POINT.get(str(names[k]), "cam3") if k >= 0 else "cam1"
                            for k in pidx], dtype=object)
        else:
            cam = np.where(df["y_m"].to_numpy() < 11.0, "cam1", "cam3")
        track = np.where(np.arange(len(df)) < len(df) // 2, "17", "23")  # a track id switch
        if extra is not None:
            df = pd.concat([df.assign(camera=cam, track=track),
                            extra.assign(track=extra["camera"].str.replace("cam", "c") + "-5")],
                           ignore_index=True).sort_values("t_s", kind="stable")
            cam, track = df["camera"].to_numpy(), df["track"].to_numpy()
        o = pd.DataFrame({
            "t": df["t_s"].round(3), "camera": cam, "track": track,
            "x": df["x_m"].round(4), "y": df["y_m"].round(4),
            "confidence": np.clip(rng.normal(0.9, 0.04, len(df)), 0.5, 0.99).round(3),
        })
        if fmt == "mqtt":
            write_capture(out / f"{name}.{ext}", cv_messages(o, mq))
        else:
            _write(o, out / f"{name}.{ext}")

    write_uwb(trip, "uwb_static_tripod", "27197", 1980)
    write_uwb(hum, "uwb_static_human", "27196", 1250)
    extra = extra_camera_detections(m["CV static"], gt, t_hum, s,
                                    np.random.default_rng([s.seed, 5]))
    write_cv(cv, cp, "cv_static", extra)
    write_uwb(wu, "uwb_mobile", "27196", 1250)
    write_cv(wc, None, "cv_mobile")
    # The two-person scene: its own random streams, so the rest of the sample is unchanged.
    t_pair = float(route["t_s"].iloc[-1]) + 120.0
    people, pu, pc = pair_scene(m, t_pair, s, np.random.default_rng([s.seed, 21]))
    people.round(4).to_csv(out / "people.csv", index=False)
    pair_rng = np.random.default_rng([s.seed, 22])
    o = pd.DataFrame({"timestamp": pu["t_s"].round(3), "tag": "27198",
                      "x": np.rint(pu["x_m"] * 1000).astype("int64"),
                      "y": np.rint(pu["y_m"] * 1000).astype("int64"),
                      "z": 1250 + pair_rng.integers(-40, 41, len(pu))})
    oc = pd.DataFrame({"t": pc["t_s"].round(3), "camera": "cam1", "track": pc["track"],
                       "x": pc["x_m"].round(4), "y": pc["y_m"].round(4),
                       "confidence": np.clip(pair_rng.normal(0.9, 0.04, len(pc)), 0.5,
                                             0.99).round(3)})
    if fmt == "mqtt":
        pmq = np.random.default_rng([s.seed, 23])
        write_capture(out / f"uwb_pair.{ext}", pozyx_messages(o, pmq))
        write_capture(out / f"cv_pair.{ext}", cv_messages(oc, pmq))
    else:
        _write(o, out / f"uwb_pair.{ext}")
        _write(oc, out / f"cv_pair.{ext}")
    (out / "generating_models.json").write_bytes(orjson.dumps(
        {"models": [mm.to_dict() for mm in m.values()],
         "settings": s.__dict__}, option=orjson.OPT_INDENT_2))
    manifest = out / "campaign.toml"
    regions = "\n".join(
        "[[cameras.regions]]\ncamera = \"{}\"\npolygon = {}\n".format(
            r["camera"], r["polygon"]) for r in SAMPLE_REGIONS)
    # The calibration the manifest's CV source uses is made from the campaign itself.
    (out / "cameras.json").write_bytes(b'{"schema": "rtls-eval/cameras/1", "cells": []}')
    sources = MQTT_SOURCES if fmt == "mqtt" else TABLE_SOURCES.format(fmt=fmt, ext=ext)
    manifest.write_text(MANIFEST.format(seed=s.seed, sources=sources, regions=regions))

    (out / "cameras.json").write_bytes(evaluate_cameras(manifest).calibration.to_json())
    return manifest


def pozyx_messages(o: pd.DataFrame, rng: np.random.Generator, *, p_fail: float = 0.01
                   ) -> Iterator[bytes]:
    """Capture lines of Pozyx v1 position messages (one update per message, topic
    ``tags``) for the rows of ``o`` (timestamp [s], tag, x, y, z [mm]).

    Receive times lag by the Pozyx latency (about 30 ms); a fraction ``p_fail`` of extra
    updates has ``success: false`` (no position), as a real stream does."""
    n = len(o)
    lat = 0.025 + rng.gamma(4.0, 0.002, n)
    fail = rng.random(n) < p_fail
    t = o["timestamp"].to_numpy()
    tags, xs, ys, zs = (o[c].tolist() for c in ("tag", "x", "y", "z"))
    t_prev = -np.inf
    for k in range(n):
        ts = float(t[k])
        lat_ms = round(float(lat[k]) * 1000.0, 1)
        rates = {"update": 50.0, "success": 49.5}
        upd = pozyx.encode_update(str(tags[k]), ts, (int(xs[k]), int(ys[k]), int(zs[k])),
                                  latency_ms=lat_ms, rates=rates)
        t_rx = max(t_prev, round(ts + float(lat[k]), 6))
        t_prev = t_rx
        yield capture_line(t_rx, pozyx.POZYX_TOPICS[0], 1, False, orjson.dumps([upd]))[0]
        if fail[k]:
            bad = pozyx.encode_update(str(tags[k]), round(ts + 0.01, 3), None,
                                      latency_ms=lat_ms, rates=rates)
            t_prev = round(t_prev + 0.01, 6)
            yield capture_line(t_prev, pozyx.POZYX_TOPICS[0], 1, False,
                               orjson.dumps([bad]))[0]


def cv_messages(o: pd.DataFrame, rng: np.random.Generator) -> Iterator[bytes]:
    """Capture lines of CV detection messages (one per camera frame, topic
    ``cv/<camera>/detections``) for the rows of ``o`` (t [s], camera, track, x, y [m],
    confidence); receive times lag by about 60 ms."""
    t = o["t"].to_numpy()
    cams, tracks, xs, ys, cs = (o[c].tolist() for c in ("camera", "track", "x", "y",
                                                         "confidence"))
    n = len(o)
    lat = 0.05 + rng.gamma(4.0, 0.004, n)
    t_prev = -np.inf
    k = 0
    while k < n:
        j = k + 1
        while j < n and t[j] == t[k] and cams[j] == cams[k]:
            j += 1
        payload = cv.encode_frame(float(t[k]), str(cams[k]),
                                  [(tracks[i], xs[i], ys[i], cs[i]) for i in range(k, j)])
        t_rx = max(t_prev, round(float(t[k]) + float(lat[k]), 6))
        t_prev = t_rx
        yield capture_line(t_rx, cv.topic_of(str(cams[k])), 1, False,
                           orjson.dumps(payload))[0]
        k = j


def _write(df: pd.DataFrame, path: Path) -> None:
    if path.suffix == ".parquet":
        df.to_parquet(path, index=False)
    else:
        df.to_csv(path, index=False)


def range_log_campaign(out_dir: str | Path, *, nlos_fraction: float = 0.0,
                       bias_sd_m: float = 0.2, noise_m: float = 0.05, seconds: float = 200.0,
                       rate_hz: float = 10.0, huber_m: float | str | None = None,
                       seed: int = 0) -> Path:
    """Write a range-log campaign with known truth: a tag walking a smooth loop among 8
    anchors (20 x 15 m, heights 2-3 m), every anchor ranged at each update, each range off
    by its anchor's constant bias (sd ``bias_sd_m``), Gaussian noise (``noise_m``) and, on
    a ``nlos_fraction`` of the ranges, an NLOS excess of 1-3 m; the reference trajectory of
    the tag; a ``campaign.toml`` with one mobile configuration (``huber_m`` on the source
    when given).

    Returns
    -------
    pathlib.Path
        The manifest.
    """
    rng = np.random.default_rng(seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    anchors = pd.DataFrame({
        "anchor": [f"A{i}" for i in range(8)],
        "x_m": [0.0, 10.0, 20.0, 20.0, 20.0, 10.0, 0.0, 0.0],
        "y_m": [0.0, 0.0, 0.0, 7.5, 15.0, 15.0, 15.0, 7.5],
        "z_m": [2.0, 3.0, 2.0, 3.0, 2.0, 3.0, 2.0, 3.0]})
    t = 1_700_000_000.0 + np.arange(0.0, seconds, 1.0 / rate_hz)
    u = 2 * np.pi * (t - t[0]) / 60.0
    xy = np.c_[10 + 6 * np.cos(u) + np.sin(3 * u), 7.5 + 4 * np.sin(u)]
    bias = rng.normal(0.0, bias_sd_m, len(anchors))
    a = anchors[["x_m", "y_m", "z_m"]].to_numpy()
    true = np.sqrt(((xy[:, None, :] - a[None, :, :2]) ** 2).sum(axis=2) + a[None, :, 2] ** 2)
    r = true + bias[None, :] + rng.normal(0.0, noise_m, true.shape)
    nlos = rng.random(true.shape) < nlos_fraction
    r[nlos] += rng.uniform(1.0, 3.0, int(nlos.sum()))
    log = pd.DataFrame({"t": np.repeat(t, len(anchors)), "tag": "tag0",
                        "anchor": np.tile(anchors["anchor"].to_numpy(), t.size),
                        "range": r.ravel()})
    log.to_csv(out / "ranges.csv", index=False, float_format="%.5f")
    anchors.to_csv(out / "anchors.csv", index=False)
    tr = np.arange(t[0] - 1.0, t[-1] + 1.0, 0.01)
    ur = 2 * np.pi * (tr - t[0]) / 60.0
    pd.DataFrame({"t": tr, "x": 10 + 6 * np.cos(ur) + np.sin(3 * ur),
                  "y": 7.5 + 4 * np.sin(ur)}).to_csv(out / "reference.csv", index=False,
                                                    float_format="%.5f")
    loss = "" if huber_m is None else (f'huber_m = "{huber_m}"\n' if isinstance(huber_m, str)
                                       else f"huber_m = {huber_m}\n")
    (out / "campaign.toml").write_text(f"""[sources.tag]
system = "uwb"
format = "ranges"
path = "ranges.csv"
anchors = "anchors.csv"
window_s = 0.001
columns = {{ t_s = "t", id = "tag", anchor = "anchor", range_m = "range" }}
{loss}
[[mobile]]
name = "tag0"
source = "tag"
reference = {{ path = "reference.csv", columns = {{ t_s = "t", x_m = "x", y_m = "y" }} }}
""")
    return out / "campaign.toml"
