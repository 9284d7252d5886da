"""Digital twins (rtls_eval.twin): the parts against closed forms and independent
implementations, the validation of docs/twin.md (round trip, out of sample, the iid negative
control), the bad inputs, and the CLI."""

from __future__ import annotations

import math

import numpy as np
import orjson
import pandas as pd
import pytest
from scipy import stats

import rtls_eval
from conftest import SAMPLE, run_captured, run_cli
from rtls_eval.exceptions import InputError
from rtls_eval.models.error_model import ErrorModel
from rtls_eval.simulate import simulate_campaign
from rtls_eval.twin import validate as V
from rtls_eval.twin.availability import Availability, gap_lengths
from rtls_eval.twin.dependence import VarModel
from rtls_eval.twin.document import TwinSet, fit_twins
from rtls_eval.twin.field import SpatialField, _kernel
from rtls_eval.twin.model import TwinModel


@pytest.fixture(scope="module")
def sample():
    return rtls_eval.evaluate(SAMPLE / "campaign.toml")


@pytest.fixture(scope="module")
def twins(sample) -> TwinSet:
    return fit_twins(sample)


# --------------------------------------------------------------------------- the parts

def test_var_recovers_a_known_process_and_its_order():
    a1 = np.array([[0.6, 0.2], [-0.1, 0.5]])
    a2 = np.array([[-0.3, 0.0], [0.1, 0.2]])
    sigma = np.array([[1.0, 0.3], [0.3, 0.5]])
    true = VarModel(np.stack([a1, a2]), sigma)
    rng = np.random.default_rng(1)
    n = 100_000
    e = rng.multivariate_normal([0, 0], sigma, size=n + 200)
    z = np.zeros((n + 200, 2))
    for t in range(2, n + 200):  # the reference recursion, written out
        z[t] = a1 @ z[t - 1] + a2 @ z[t - 2] + e[t]
    z = z[200:]
    fit = VarModel.fit(z, np.array([0]), bias_replicates=0)
    assert fit.order == 2
    se = 4 / math.sqrt(n)  # coefficient standard errors are about 1/sqrt(n)
    np.testing.assert_allclose(fit.coefficients, true.coefficients, atol=4 * se)
    np.testing.assert_allclose(fit.innovation_cov, sigma, atol=0.02)
    # the model's stationary covariance is the sample covariance of the process
    np.testing.assert_allclose(true.stationary_cov(), np.cov(z.T), rtol=0.05)
    # simulations have unit marginal variances and the fitted lag-1 correlation
    sim = true.simulate(n, rng)[0]
    np.testing.assert_allclose(sim.var(axis=0), 1.0, atol=0.03)
    r = np.corrcoef(sim[1:, 0], sim[:-1, 0])[0, 1]
    assert r == pytest.approx(np.corrcoef(z[1:, 0], z[:-1, 0])[0, 1], abs=0.02)


def test_var_bias_correction_removes_the_short_series_bias():
    phi, n = 0.95, 200
    rng = np.random.default_rng(11)
    raw, corrected = [], []
    for _ in range(100):  # short AR(1) series: least squares is biased low
        e = rng.standard_normal(n + 500)
        z = np.zeros(n + 500)
        for t in range(1, n + 500):
            z[t] = phi * z[t - 1] + e[t]
        z = z[500:, None]
        raw.append(VarModel.fit(z, np.array([0]), max_order=1, min_rows=50, bias_replicates=0)
                   .coefficients[0, 0, 0])
        corrected.append(VarModel.fit(z, np.array([0]), max_order=1, min_rows=50)
                         .coefficients[0, 0, 0])
    # the first-order bias of least squares without a mean, -2 phi / n (White 1961),
    # and the corrected fit much closer
    assert np.mean(raw) - phi == pytest.approx(-2 * phi / n, abs=0.005)
    assert abs(np.mean(corrected) - phi) < 0.4 * abs(np.mean(raw) - phi)


def test_var_modes_equal_the_step_by_step_recursion():
    a1 = np.array([[0.6, 0.2, 0.0], [-0.1, 0.5, 0.1], [0.0, 0.1, 0.9]])
    a2 = np.array([[-0.3, 0.0, 0.0], [0.1, 0.2, 0.0], [0.0, 0.0, 0.05]])
    m = VarModel(np.stack([a1, a2]), 0.5 * np.eye(3))
    rng = np.random.default_rng(12)
    e, state = rng.standard_normal((3, 4000, 3)), rng.standard_normal((3, 6))
    fast = m.recursion(e, state)
    slow = m.recursion(e, state, modes=False)
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-10)
    # and the recursion itself, written out for one replicate
    z = np.zeros((4000 + 2, 3))
    z[1], z[0] = state[0, :3], state[0, 3:]
    for t in range(2, 4002):
        z[t] = a1 @ z[t - 1] + a2 @ z[t - 2] + e[0, t - 2]
    np.testing.assert_allclose(slow[0], z[2:], atol=1e-10)


def test_var_integrated_time_of_an_ar1_is_the_closed_form():
    phi = 0.9
    m = VarModel(np.array([[[phi]]]), np.array([[1 - phi**2]]))
    assert m.integrated_time()[0] == pytest.approx((1 + phi) / (1 - phi), rel=1e-6)


def test_var_lags_do_not_cross_segments_or_gaps():
    rng = np.random.default_rng(2)
    z = rng.standard_normal((3000, 1))
    z[::2] = np.nan  # no two consecutive slots: nothing to fit a lag on
    m = VarModel.fit(z, np.array([0]))
    assert m.order == 0 and "too few consecutive samples" in m.note


def test_availability_recovers_the_chain():
    truth = Availability(0.05, 0.4)
    rng = np.random.default_rng(3)
    mask = truth.simulate(200_000, rng)
    fit = Availability.fit(mask, np.array([0]))
    assert fit.p_on_off == pytest.approx(0.05, rel=0.05)
    assert fit.p_off_on == pytest.approx(0.4, rel=0.05)
    assert mask.mean() == pytest.approx(truth.on_fraction, abs=0.01)
    gaps = gap_lengths(mask, np.array([0]))
    # off runs of a two-state chain are geometric with mean 1 / p(off -> on)
    assert gaps.mean() == pytest.approx(1 / 0.4, rel=0.05)
    freq = np.bincount(gaps, minlength=7)[1:7] / gaps.size
    np.testing.assert_allclose(freq, stats.geom(0.4).pmf(np.arange(1, 7)), atol=0.015)


def test_gap_lengths_by_hand():
    m = np.array([1, 0, 0, 1, 1, 0, 1, 0, 0, 0], dtype=bool)
    assert gap_lengths(m, np.array([0])).tolist() == [2, 1, 3]
    # a segment boundary inside the last run splits it
    assert gap_lengths(m, np.array([0, 8])).tolist() == [2, 1, 1, 2]


def test_field_loo_is_the_brute_force_gaussian_process():
    rng = np.random.default_rng(4)
    xy = rng.uniform(0, 10, (9, 2))
    v = np.sin(xy[:, :1] / 3.0) + 0.05 * rng.standard_normal((9, 1))
    var = np.full(9, 0.05**2)
    f = SpatialField.fit(xy, v, var)
    s2 = f.signal_variance
    for length, logp in f.cv.items():  # each candidate: refit without each point
        total = 0.0
        for i in range(9):
            k = np.arange(9) != i
            yc = v[k, 0] - v[:, 0].mean()
            kk = s2 * _kernel(xy[k], xy[k], length) + np.diag(var[k])
            kq = s2 * _kernel(xy[i:i + 1], xy[k], length)
            mu = (kq @ np.linalg.solve(kk, yc))[0]
            sd2 = s2 + var[i] - (kq @ np.linalg.solve(kk, kq.T))[0, 0]
            total += stats.norm(mu, math.sqrt(sd2)).logpdf(v[i, 0] - v[:, 0].mean())
        assert logp == pytest.approx(total, rel=1e-6, abs=1e-8)
    # a smooth field: the chosen length is not the shortest
    assert f.length_m > min(f.cv)


def test_field_keeps_noiseless_values_and_clamps_outside_the_support():
    xy = np.array([[0.0, 0.0], [2.0, 0.0], [4.0, 0.0], [6.0, 0.0]])
    v = np.array([[0.1, -0.1], [0.3, 0.0], [-0.2, 0.2], [0.0, 0.1]])
    f = SpatialField.fit(xy, v, np.full(4, 1e-10))
    q = f.at(xy)
    np.testing.assert_allclose(q.value, v, atol=1e-5)
    assert not q.extrapolated.any() and np.all(q.sd < 1e-3)
    far = f.at(np.array([[30.0, 5.0], [-9.0, 0.0]]))
    assert far.extrapolated.all()
    np.testing.assert_allclose(far.value, v[[3, 0]], atol=1e-5)  # the nearest support's


# --------------------------------------------------------------------------- validation

def test_round_trip_reproduces_the_recording(sample, twins, tmp_path):
    manifest = simulate_campaign(tmp_path / "twin", twins=twins, layout=sample, fmt="mqtt", seed=1)
    sim = rtls_eval.evaluate(manifest, bootstrap=0)
    checks = V.round_trip(sample, sim, twins.twins, replicates=10, seed=1)
    failed = [(c.configuration, c.check, c.simulated, c.low, c.high) for c in checks
              if not c.passed]
    assert not failed
    kinds = {c.check.split(".")[0].split(" ")[0] for c in checks}
    assert kinds == {"table3", "table4", "tau_int", "point", "gaps"}
    # every twinned configuration is checked, and static ones at every GT point
    assert {c.configuration for c in checks} == set(twins.twins)
    assert sum(c.check.startswith("point") for c in checks) == 3 * 11
    # the simulated campaign went through the readers: the same tags and counts
    for c in sim.configurations:
        if c.name in twins.twins:
            o = next(x for x in sample.configurations if x.name == c.name)
            assert abs(c.n - o.n) <= 0.03 * o.n


def test_iid_perturb_fails_the_dependence_and_point_checks(sample, twins):
    rng = np.random.default_rng(5)
    for c in sample.configurations:
        if c.name not in twins.twins:
            continue
        f = c.errors.frame
        gt = f[["x_gt_m", "y_gt_m"]].to_numpy()
        em = ErrorModel.gamma(c.gamma.shape, c.gamma.scale)
        frames = []
        for _ in range(10):
            e = em.perturb(gt, rng) - gt
            frames.append(f[["t_s", "id", "point"]].assign(error_m=np.hypot(*e.T)))
        checks = {x.check: x for x in V.compare(c, frames, rate_hz=twins[c.name].rate_hz)}
        assert not checks["tau_int"].passed and checks["tau_int"].simulated < 2.0
        if c.kind == "static":
            assert sum(not x.passed for k, x in checks.items() if k.startswith("point")) >= 3
        # the marginal is the right Gamma: Table 4 passes, so the failures above are the
        # dependence and the per-point biases, not the magnitudes
        assert checks["table4.shape"].passed


def test_out_of_sample_band_holds_the_second_half_of_the_walk(sample):
    checks = V.out_of_sample(sample, "UWB mobile", n_simulations=200, seed=0)
    assert len(checks) == len(V.TABLE3_STATS)
    assert all(c.passed for c in checks), [(c.check, c.recorded, c.low, c.high)
                                            for c in checks]
    # a band that excludes a clearly wrong value: twice the recorded mean
    mean = next(c for c in checks if c.check == "out_of_sample.mean")
    assert not mean.low <= 2 * mean.recorded <= mean.high


def test_simulated_formats_give_the_same_tables(sample, twins, tmp_path):
    res = {}
    for fmt in ("csv", "parquet", "mqtt"):
        m = simulate_campaign(tmp_path / fmt, twins=twins, layout=sample, fmt=fmt, seed=3,
                              configurations=["UWB (tripod)", "CV mobile"])
        res[fmt] = {c.name: c.stats for c in rtls_eval.evaluate(m, bootstrap=0).configurations}
    assert set(res["csv"]) == {"UWB (tripod)", "CV mobile"}
    for name, st in res["csv"].items():
        assert st.n == res["parquet"][name].n == res["mqtt"][name].n
        assert st.mean == pytest.approx(res["parquet"][name].mean, rel=1e-12)
        assert st.mean == pytest.approx(res["mqtt"][name].mean, abs=1e-3)  # mm rounding


def test_simulate_reports_dropouts_and_blind_regions(twins):
    cv = twins["CV mobile"]
    t = np.arange(0.0, 120.0, 0.1)
    track = np.column_stack([np.full(t.size, 7.0), 4.0 + 0.14 * t])  # y 4 -> 21 m
    s = cv.simulate(t, track, np.random.default_rng(6))
    c = s.counts
    assert c["slots"] == c["reported"] + c["dropped"] + c["blind"]
    assert c["slots"] == pytest.approx((t[-1] - t[0]) * cv.rate_hz + 1, abs=1)
    # x = 7 m, y > 15 m is outside every camera region of the sample
    blind = cv.availability.blind(track)
    assert blind.any() and not blind.all()
    assert not ((s.truth["x_gt_m"] == 7.0) & (s.truth["y_gt_m"] > 15.01)).any()
    assert set(s.positions.columns) == {"t_s", "system", "id", "x_m", "y_m", "z_m", "camera"}
    # reported fraction of the seen slots is the chain's on fraction
    seen = c["slots"] - c["blind"]
    assert c["reported"] / seen == pytest.approx(cv.availability.on_fraction, abs=0.08)


# --------------------------------------------------------------------------- bad input

def test_too_few_samples_fall_back_to_iid_with_a_warning(sample):
    f = next(c for c in sample.configurations if c.name == "UWB mobile").errors.frame
    t0 = float(f["t_s"].min())
    tw = TwinModel.fit(sample, "UWB mobile", window=(t0, t0 + 1.5))
    assert tw.dependence.order == 0
    doc = orjson.loads(TwinSet({tw.name: tw}).to_json())
    w = doc["twins"][0]["warnings"]
    assert any("too few consecutive samples" in x for x in w)
    assert doc["twins"][0]["dependence"]["model"] == "iid"
    with pytest.raises(InputError, match="a twin needs at least"):
        TwinModel.fit(sample, "UWB mobile", window=(t0, t0 + 0.2))


def test_a_track_outside_the_support_is_flagged_and_clamped(twins):
    tw = twins["UWB (tripod)"]
    t = np.arange(0.0, 60.0, 0.02)
    far = np.column_stack([np.full(t.size, 80.0), np.full(t.size, -40.0)])
    s = tw.simulate(t, far, np.random.default_rng(7))
    assert s.counts["extrapolated"] == s.counts["reported"] > 0
    assert s.truth["extrapolated"].all()
    near = tw.bias.support_m[np.argmin(np.hypot(*(tw.bias.support_m - far[0]).T))]
    np.testing.assert_allclose(tw.bias.at(far[:1]).value, tw.bias.at(near[None]).value)


def test_twin_json_round_trip_and_schema_errors(twins, tmp_path):
    p = twins.save(tmp_path / "twin.json")
    back = TwinSet.load(p)
    assert list(back.twins) == list(twins.twins) and back.skipped == twins.skipped
    t = np.arange(0.0, 20.0, 0.1)
    xy = np.column_stack([6.0 + 0.05 * t, 5.0 + 0.5 * t])
    for name in ("UWB mobile", "CV static"):
        a = twins[name].simulate(t, xy, np.random.default_rng(8)).positions
        b = back[name].simulate(t, xy, np.random.default_rng(8)).positions
        pd.testing.assert_frame_equal(a, b)
    doc = orjson.loads(p.read_bytes())
    doc["schema"] = "rtls-eval/twin/0"
    (tmp_path / "old.json").write_bytes(orjson.dumps(doc))
    with pytest.raises(InputError, match="another version"):
        TwinSet.load(tmp_path / "old.json")
    (tmp_path / "other.json").write_bytes(b'{"schema": "rtls-eval/results/1"}')
    with pytest.raises(InputError, match="not a twin JSON"):
        TwinSet.load(tmp_path / "other.json")
    doc["schema"] = "rtls-eval/twin/1"
    del doc["twins"][1]["dependence"]
    (tmp_path / "bad.json").write_bytes(orjson.dumps(doc))
    with pytest.raises(InputError, match=r"twins\[1\]") as ei:
        TwinSet.load(tmp_path / "bad.json")
    assert "dependence" in str(ei.value) and "bad.json" in str(ei.value)
    with pytest.raises(InputError, match=r"no twin of 'static case'.*a delta"):
        twins["static case"]
    # one twin alone, to and from JSON
    one = TwinModel.from_json(twins["UWB mobile"].to_json())
    pd.testing.assert_frame_equal(
        one.simulate(t, xy, np.random.default_rng(9)).positions,
        twins["UWB mobile"].simulate(t, xy, np.random.default_rng(9)).positions)
    assert TwinModel.from_json(p, "CV static").name == "CV static"
    with pytest.raises(InputError, match="several twins"):
        TwinModel.from_json(p)


def test_deltas_and_detectors_are_skipped_with_the_reason(twins):
    assert set(twins.skipped) == {"static case", "mobile case", "CV detector"}
    assert "a detection" in twins.skipped["CV detector"]


# --------------------------------------------------------------------------- CLI

def test_cli_fit_and_simulate(tmp_path, capsys):
    out = tmp_path / "twin.json"
    code, text, _ = run_captured(["twin", "fit", str(SAMPLE / "campaign.toml"), "-o",
                                  str(out), "-q"], capsys)
    assert code == 0 and out.is_file() and "no twin of static case" in text
    tr = tmp_path / "track.csv"
    t = np.arange(0, 30, 0.1)  # up the aisle of the sample, GT5 -> GT10
    pd.DataFrame({"t_s": t, "x_m": 9.9, "y_m": 8.1 + 0.33 * t}).to_csv(tr, index=False)
    pos = tmp_path / "pos.csv"
    code, text, err = run_captured(["twin", "simulate", str(out), "--configuration",
                                    "UWB mobile", "--track", str(tr), "-o", str(pos)], capsys)
    assert code == 0, err
    assert "outside the bias field's support" not in err  # along the aisle: supported
    df = pd.read_csv(pos)
    assert list(df.columns) == ["t_s", "system", "id", "x_m", "y_m", "z_m"]
    assert (df["id"].astype(str) == "27196").all() and df["t_s"].is_monotonic_increasing
    assert len(df) == pytest.approx(30 * 50 * 0.97, rel=0.05)


def test_cli_bad_track_names_the_line(tmp_path, capsys):
    out = tmp_path / "twin.json"
    assert run_cli(["twin", "fit", str(SAMPLE / "campaign.toml"), "-o", str(out), "-q"]) == 0
    tr = tmp_path / "track.csv"
    tr.write_text("t_s,x_m,y_m\n0,1,2\n0.1,1,x\n")
    code, _, text = run_captured(["twin", "simulate", str(out), "--configuration",
                                  "UWB mobile", "--track", str(tr), "-o",
                                  str(tmp_path / "p.csv")], capsys)
    assert code == 1 and "track.csv:3" in text and "y_m" in text
    assert not (tmp_path / "p.csv").exists()
    tr.write_text("t_s,x_m,y_m\n1,1,2\n0.5,1,2\n")
    code, _, text = run_captured(["twin", "simulate", str(out), "--configuration",
                                  "UWB mobile", "--track", str(tr), "-o",
                                  str(tmp_path / "p.csv")], capsys)
    assert code == 1 and "time goes back" in text and "track.csv:3" in text
    code, _, text = run_captured(["twin", "simulate", str(out), "--configuration", "nope",
                                  "--track", str(tr), "-o", str(tmp_path / "p.csv")], capsys)
    assert code == 1 and "no twin of 'nope'" in text


def test_simulate_a_new_layout(twins, tmp_path):
    """A manifest read as a layout (its source files do not exist yet): the twins simulate
    its windows and route, and the written campaign evaluates."""
    import shutil

    lay = tmp_path / "layout"
    lay.mkdir()
    for f in ("gt_points.csv", "route.csv", "static_windows_human.csv"):
        shutil.copy(SAMPLE / f, lay / f)
    (lay / "campaign.toml").write_text(
        '[campaign]\nname = "new hall"\n[ground_truth]\npoints = "gt_points.csv"\n'
        '[sources.tag]\nsystem = "uwb"\nformat = "pozyx-mqtt"\npath = "tag.jsonl.gz"\n'
        'tags = ["27196"]\n'
        '[[static]]\nname = "standing"\nsource = "tag"\nwindows = "static_windows_human.csv"\n'
        '[[mobile]]\nname = "walking"\nsource = "tag"\nroute = "route.csv"\n')
    with pytest.raises(InputError, match="file not found"):
        rtls_eval.load_campaign(lay / "campaign.toml")  # as a campaign: no data yet
    m = simulate_campaign(tmp_path / "sim", twins=twins, layout=lay / "campaign.toml", seed=4,
                          twin_of={"standing": "UWB (human)", "walking": "UWB mobile"})
    res = {c.name: c for c in rtls_eval.evaluate(m, bootstrap=0).configurations}
    assert set(res) == {"standing", "walking"}
    w = pd.read_csv(lay / "static_windows_human.csv")
    slots = ((w["t_end_s"] - w["t_start_s"]) * 50).sum()
    on = twins["UWB (human)"].availability.on_fraction
    assert res["standing"].n == pytest.approx(slots * on, rel=0.02)
    # the same ground truth as the recording: the twin's own Gamma comes back
    for name, tw in (("standing", "UWB (human)"), ("walking", "UWB mobile")):
        g = res[name].gamma
        mean = twins[tw].marginal.mean_m
        assert g.shape * g.scale == pytest.approx(mean, rel=0.15)


def test_cli_check_runs_the_round_trip(capsys):
    import json

    code, out, err = run_captured(["twin", "check", str(SAMPLE / "campaign.toml"),
                                   "--replicates", "4", "--seed", "1", "-q", "--json"],
                                  capsys)
    doc = json.loads(out)
    assert code == 0, err
    assert doc["failed"] == 0 and len(doc["checks"]) == 92
    assert {c["configuration"] for c in doc["checks"]} >= {"UWB (human)", "CV mobile"}


def test_directions_follow_the_recording_not_a_uniform_circle(sample, twins):
    """Per GT point, the mean error vector (dx, dy) of the twin's simulations is the
    recording's within two standard errors (its bias has a direction); the iid perturb's is
    zero."""
    from rtls_eval.twin.scene import recorded_tracks

    c = next(x for x in sample.configurations if x.name == "UWB (tripod)")
    f = c.errors.frame
    rng = np.random.default_rng(13)
    sims = []
    for _ in range(5):
        for tag, t, xy in recorded_tracks(c):
            s = twins[c.name].simulate(t, xy, rng, id=tag)
            d = s.positions[["x_m", "y_m"]].to_numpy() - s.truth[["x_gt_m", "y_gt_m"]].to_numpy()
            sims.append(pd.DataFrame({"x_gt": s.truth["x_gt_m"], "y_gt": s.truth["y_gt_m"],
                                      "dx": d[:, 0], "dy": d[:, 1]}))
    sim = pd.concat(sims)
    hits = 0
    f = f.assign(dx_m=f["x_m"] - f["x_gt_m"], dy_m=f["y_m"] - f["y_gt_m"])
    for p, g in f.groupby("point", observed=True):
        sg = sim[np.isclose(sim["x_gt"], g["x_gt_m"].iloc[0])
                 & np.isclose(sim["y_gt"], g["y_gt_m"].iloc[0])]
        rec = g[["dx_m", "dy_m"]].mean().to_numpy()
        if len(sg) == 0 or np.hypot(*rec) < 0.02:
            continue
        tau = V.tau_int(g.assign(error_m=g["dx_m"] - g["dx_m"].min() + 1e-3), True)
        se = g[["dx_m", "dy_m"]].std().to_numpy() * math.sqrt(tau / len(g))
        got = sg[["dx", "dy"]].mean().to_numpy()
        assert np.all(np.abs(got - rec) <= 2.5 * se * math.sqrt(1 + 1 / 5)), (p, rec, got, se)
        hits += 1
    assert hits >= 5  # points with a bias of 2 cm or more, each reproduced
    em = ErrorModel.gamma(c.gamma.shape, c.gamma.scale)
    gt = f[["x_gt_m", "y_gt_m"]].to_numpy()
    e = em.perturb(gt, np.random.default_rng(14)) - gt
    assert np.hypot(*e.mean(axis=0)) < 0.005  # uniform directions: no bias anywhere


def test_the_one_campaign_simulator_refuses_a_mixed_request(tmp_path):
    """``simulate_campaign`` is the paper-model campaign or the twins' one, never a guess
    between them."""
    with pytest.raises(InputError, match="needs the layout"):
        simulate_campaign(tmp_path / "a", twins=TwinSet({}))
    with pytest.raises(InputError, match="give twins too"):
        simulate_campaign(tmp_path / "b", layout=SAMPLE)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
