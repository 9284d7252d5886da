"""Time and frame registration (issue 17): a known clock offset and a known frame
transform are recovered from simulated walks, and what cannot be estimated is refused."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

import rtls_eval
from conftest import run_cli
from rtls_eval.engine.registration import umeyama
from rtls_eval.exceptions import InputError

T0 = 1_700_000_000.0


def path(t):
    """A walk on an ellipse at ~1 m/s (the reference)."""
    w = 2 * math.pi / 60.0
    return np.c_[10 + 8 * np.cos(w * (t - T0)), 8 + 5 * np.sin(w * (t - T0))]


MANIFEST = """
[sources.uwb]
system = "uwb"
format = "csv"
path = "uwb.csv"
columns = {{ t_s = "t", x_m = "x", y_m = "y" }}
{source}

[[mobile]]
name = "walk"
source = "uwb"
reference = {{ path = "ref.csv", columns = {{ t_s = "t", x_m = "x", y_m = "y" }} }}
{config}
"""


def campaign(tmp_path, *, offset=0.0, source="", config="", frame=None, still=False,
             noise=0.05):
    rng = np.random.default_rng(11)
    tr = np.arange(T0 - 5, T0 + 125, 0.01)
    ref = path(tr) if not still else np.tile([[3.0, 4.0]], (tr.size, 1))
    pd.DataFrame({"t": tr, "x": ref[:, 0], "y": ref[:, 1]}).to_csv(tmp_path / "ref.csv",
                                                                    index=False)
    t_true = np.arange(T0, T0 + 120, 0.1)
    p = (path(t_true) if not still else np.tile([[3.0, 4.0]], (t_true.size, 1)))
    p = p + rng.normal(0, noise, p.shape)
    if frame is not None:
        p = frame(p)
    pd.DataFrame({"t": t_true - offset, "x": p[:, 0], "y": p[:, 1]}).to_csv(
        tmp_path / "uwb.csv", index=False)
    m = tmp_path / "campaign.toml"
    m.write_text(MANIFEST.format(source=source, config=config))
    return m


@pytest.mark.parametrize("offset", [0.2, -0.2])
def test_a_known_clock_offset_is_recovered_within_5_ms(tmp_path, offset):
    m = campaign(tmp_path, offset=offset, source='offset_s = "estimate"')
    res = rtls_eval.evaluate(m, models=False)
    est = res.registration["offsets"]["uwb"]
    assert est["offset_s"] == pytest.approx(offset, abs=0.005)
    lo, hi = est["ci95_s"]
    assert lo <= est["offset_s"] <= hi and hi - lo < 0.05
    assert est["error_after_m"] < 0.5 * est["error_before_m"]  # 20 cm of motion removed
    assert res["walk"].stats.rmse == pytest.approx(est["error_after_m"], rel=1e-6)
    # and it is printed and written, not applied silently
    assert run_cli(["fit", str(m), "--out", str(tmp_path / "o"), "--no-models",
                    "--no-figures", "-q"]) == 0
    doc = json.loads((tmp_path / "o" / "results.json").read_text())
    assert doc["registration"]["offsets"]["uwb"]["offset_s"] == pytest.approx(offset,
                                                                            abs=0.005)


def test_offsets_that_cannot_be_estimated_are_refused(tmp_path):
    m = campaign(tmp_path, still=True, source='offset_s = "estimate"')
    with pytest.raises(InputError, match=r"reference moves 0\.00 m .*needs motion"):
        rtls_eval.evaluate(m, models=False)
    m = campaign(tmp_path, offset=500.0, source='offset_s = "estimate"\n'
                                               'offset_bracket_s = [-1.0, 1.0]')
    with pytest.raises(InputError, match=r"do not overlap its reference at any offset in "
                                         r"\[-1, 1\] s"):
        rtls_eval.evaluate(m, models=False)
    m = campaign(tmp_path, source='offset_s = "estimate"\noffset_bracket_s = [1.0, -1.0]')
    with pytest.raises(InputError, match=r"offset_bracket_s.*low < high"):
        rtls_eval.evaluate(m, models=False)


def test_umeyama_equals_scipy_align_vectors_rotation():
    rng = np.random.default_rng(5)
    src = rng.normal(size=(40, 3))
    rot_true = Rotation.from_euler("xyz", [10, -20, 35], degrees=True)
    dst = 1.3 * rot_true.apply(src) + [1.0, -2.0, 0.5] + rng.normal(0, 0.01, (40, 3))
    rot, _, c = umeyama(src, dst, scale=True)
    ref, _ = Rotation.align_vectors(dst - dst.mean(0), src - src.mean(0))
    np.testing.assert_allclose(rot, ref.as_matrix(), atol=1e-9)
    assert c == pytest.approx(1.3, rel=0.01)


@pytest.mark.parametrize(("kind", "scale", "axes"), [("se2", 1.0, "xy"), ("sim2", 1.05, "xy"),
                                                     ("se2", 1.0, "yx")])
def test_a_system_in_another_frame_is_registered(tmp_path, kind, scale, axes):
    """The system reports in a frame rotated by 23.5°, shifted by (4, -7) m (and scaled, or
    with its axes swapped): the transform back is recovered to 1 mm / 0.01°."""
    ang = math.radians(-23.5)
    c, s = math.cos(ang), math.sin(ang)

    def to_system(p):
        q = (p - [4.0, -7.0]) / scale  # the inverse of x_gt = scale R x + t
        q = np.c_[c * q[:, 0] - s * q[:, 1], s * q[:, 0] + c * q[:, 1]]
        return q[:, ::-1] if axes == "yx" else q

    m = campaign(tmp_path, config=f'align = "{kind}"\naxes = "{axes}"', frame=to_system,
                 noise=0.0)
    res = rtls_eval.evaluate(m, models=False)
    f = res.registration["frames"]["walk"]
    assert f["rotation_deg"] == pytest.approx(23.5, abs=0.01)
    assert f["translation_m"] == pytest.approx([4.0, -7.0], abs=1e-3)
    assert f["scale"] == pytest.approx(scale, abs=1e-5)
    assert f["rms_residual_m"] < 1e-3 and res["walk"].stats.max < 1e-3
    if kind == "se2" and axes == "xy":  # without registration the errors are metres
        m.write_text(m.read_text().replace('align = "se2"', 'align = "none"'))
        assert rtls_eval.evaluate(m, models=False)["walk"].stats.mean > 1.0


def test_a_delta_registers_one_system_to_the_other(tmp_path):
    """A camera reporting in its own frame (rotated 40°, shifted) against UWB in the site
    frame: with align on the delta, the CV-UWB difference is the systems' disagreement,
    not the frame."""
    ang = math.radians(40.0)
    c, s = math.cos(ang), math.sin(ang)

    def cam_frame(p):
        q = p - [2.0, 3.0]
        return np.c_[c * q[:, 0] + s * q[:, 1], -s * q[:, 0] + c * q[:, 1]]

    m = campaign(tmp_path, noise=0.02)
    cam = pd.read_csv(tmp_path / "uwb.csv")
    rng = np.random.default_rng(2)
    xy = cam_frame(path(cam["t"].to_numpy()) + rng.normal(0, 0.02, (len(cam), 2)))
    pd.DataFrame({"t": cam["t"], "x": xy[:, 0], "y": xy[:, 1]}).to_csv(
        tmp_path / "cv.csv", index=False)
    m.write_text(m.read_text() + '''
[sources.cv]
system = "cv"
format = "csv"
path = "cv.csv"
columns = { t_s = "t", x_m = "x", y_m = "y" }

[[mobile]]
name = "camera"
source = "cv"
reference = { path = "ref.csv", columns = { t_s = "t", x_m = "x", y_m = "y" } }

[[delta]]
name = "cv-uwb"
a = "camera"
b = "walk"
align = "se2"
''')
    res = rtls_eval.evaluate(m, models=False)
    f = res.registration["frames"]["cv-uwb"]
    assert f["rotation_deg"] == pytest.approx(40.0, abs=0.01)
    assert f["translation_m"] == pytest.approx([2.0, 3.0], abs=0.005)
    assert res["cv-uwb"].stats.mean < 0.06 and res["camera"].stats.mean > 1.0


def test_a_clock_offset_against_the_other_system_of_a_delta(tmp_path):
    """The camera's clock runs 0.15 s behind the UWB's: estimated against the UWB positions
    (offset_against the delta), not against the ground truth."""
    m = campaign(tmp_path, noise=0.03)
    rng = np.random.default_rng(3)
    t_true = np.arange(T0, T0 + 120, 0.04)
    xy = path(t_true) + rng.normal(0, 0.03, (t_true.size, 2))
    pd.DataFrame({"t": t_true - 0.15, "x": xy[:, 0], "y": xy[:, 1]}).to_csv(
        tmp_path / "cv.csv", index=False)
    m.write_text(m.read_text() + '''
[sources.cv]
system = "cv"
format = "csv"
path = "cv.csv"
columns = { t_s = "t", x_m = "x", y_m = "y" }
offset_s = "estimate"
offset_against = "cv-uwb"

[[mobile]]
name = "camera"
source = "cv"
reference = { path = "ref.csv", columns = { t_s = "t", x_m = "x", y_m = "y" } }

[[delta]]
name = "cv-uwb"
a = "camera"
b = "walk"
''')
    res = rtls_eval.evaluate(m, models=False)
    est = res.registration["offsets"]["cv"]
    assert est["configuration"] == "cv-uwb"
    # against a noisy 10 Hz reference (the other system), not the truth: within 10 ms and
    # inside its own 95% interval
    lo, hi = est["ci95_s"]
    assert est["offset_s"] == pytest.approx(0.15, abs=0.010) and lo <= 0.15 <= hi
    m.write_text(m.read_text().replace('offset_against = "cv-uwb"', 'offset_against = "nope"'))
    with pytest.raises(InputError, match="offset_against names 'nope'"):
        rtls_eval.evaluate(m, models=False)


# --- issue 39: the offset and the frame estimated together, and flags -------------------

def _walk(t):
    """A walk that identifies both a clock offset and a rotation: a lemniscate with
    straight-ish runs and turns at uneven speed (a circle at constant speed would not)."""
    u = 2 * math.pi * (t - T0) / 80.0 + 0.4 * np.sin(2 * math.pi * (t - T0) / 23.0)
    return np.c_[10 + 9 * np.sin(u), 8 + 6 * np.sin(u) * np.cos(u)]


def _circle(t):
    w = 2 * math.pi / 40.0
    return np.c_[10 + 6 * np.cos(w * (t - T0)), 8 + 6 * np.sin(w * (t - T0))]


def _registration(truth, *, offset_s, rotation_deg=0.0, translation=(0.0, 0.0),
                  scale=1.0, frame="se2", bracket=(-3.0, 3.0), seed=3):
    from rtls_eval.engine.registration import estimate_registration

    rng = np.random.default_rng(seed)
    tr = np.arange(T0 - 10, T0 + 190, 0.02)
    ref = pd.DataFrame({"t_s": tr, "x_m": truth(tr)[:, 0], "y_m": truth(tr)[:, 1]})
    t_true = np.arange(T0, T0 + 180, 0.1)
    gt = truth(t_true) + rng.normal(0, 0.05, (t_true.size, 2))
    a = math.radians(rotation_deg)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    # the system's frame: x_gt = scale R x + t, so x = R^T (x_gt - t) / scale
    own = ((gt - np.asarray(translation)) @ rot) / scale
    pos = pd.DataFrame({"t_s": t_true - offset_s, "x_m": own[:, 0], "y_m": own[:, 1]})
    return estimate_registration(pos, ref, source="uwb", configuration="walk",
                                 bracket_s=bracket, frame=frame, max_gap_s=1.0)


def test_offset_and_frame_are_estimated_jointly():
    """A known offset and rotation on a walk that identifies both: the joint estimate
    recovers them, its interval covers the truth and is not the grid step."""
    est, frame = _registration(_walk, offset_s=0.7, rotation_deg=-35.0, translation=(2, -1))
    assert est.frame == "se2" and frame is not None and frame.kind == "se2"
    assert abs(est.offset_s - 0.7) < 0.02
    assert est.ci95_s[0] <= 0.7 <= est.ci95_s[1]
    step = 6.0 / 200
    assert est.ci95_s[1] - est.ci95_s[0] != pytest.approx(2 * step, rel=1e-6)
    assert abs(frame.rotation_deg + 35.0) < 0.5
    assert frame.translation_m == pytest.approx((2, -1), abs=0.05)
    assert frame.rms_residual_m < 0.09 and frame.rms_residual_m < frame.rms_before_m
    assert est.flags == () and frame.flags == ()


def test_the_joint_profile_equals_a_refit_at_every_offset():
    """The profile from per-block sums equals Umeyama refitted on the pairs at each offset
    (the closed form is the least-squares frame, not an approximation)."""
    from rtls_eval.align import OK, interp_at
    from rtls_eval.engine.registration import _mean_square, _pair_sums

    rng = np.random.default_rng(5)
    t = np.sort(rng.uniform(T0, T0 + 60, 500))
    rt = np.arange(T0 - 5, T0 + 65, 0.05)
    rxy = _walk(rt)
    src = rng.normal(0, 3, (t.size, 2))
    for delta in (-0.5, 0.0, 0.8):
        g, code = interp_at(rt, rxy, t + delta, 1.0)
        ok = code == OK
        sums = _pair_sums(src, g, ok, np.zeros(t.size, np.int64), 1)[0]
        for kind in ("se2", "sim2"):
            rot, tvec, c = umeyama(src[ok], g[ok], scale=kind == "sim2")
            res = g[ok] - (c * (rot @ src[ok].T)).T - tvec
            want = float(np.mean((res ** 2).sum(axis=1)))
            assert float(_mean_square(sums, kind)) == pytest.approx(want, rel=1e-9)
        raw = float(np.mean(((g[ok] - src[ok]) ** 2).sum(axis=1)))
        assert float(_mean_square(sums, "none")) == pytest.approx(raw, rel=1e-9)


def test_a_circle_does_not_identify_offset_and_rotation():
    """On a circle at constant speed a time shift is a rotation: the estimate says so."""
    est, _ = _registration(_circle, offset_s=0.5, rotation_deg=20.0)
    assert any("does not identify the offset" in f and "rotation" in f for f in est.flags)


def test_an_estimate_at_the_bracket_edge_and_a_units_scale_are_flagged():
    est, _ = _registration(_walk, offset_s=2.6, frame="none", bracket=(-2.0, 2.0))
    assert any("edge of offset_bracket_s" in f for f in est.flags)
    est, frame = _registration(_walk, offset_s=0.3, scale=0.32, frame="sim2")
    assert frame is not None and frame.scale == pytest.approx(0.32, rel=0.01)
    assert any("units mismatch" in f for f in frame.flags)


def test_the_offset_is_estimated_against_a_route(tmp_path):
    """The sample's walk against its route (points about 2 s apart): the route is
    interpolated as the alignment does, whatever max_gap_s, and the true offset (0) is
    found."""
    import shutil
    import warnings

    from rtls_eval.data import sample_dir

    d = tmp_path / "s"
    shutil.copytree(sample_dir(), d)
    m = d / "campaign.toml"
    text = m.read_text()
    at = text.index("[sources.uwb_walk]")
    end = text.index("\n\n", at)
    m.write_text(text[:end] + '\noffset_s = "estimate"' + text[end:])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = rtls_eval.evaluate(m, models=False)
    o = res.registration["offsets"]["uwb_walk"]
    assert abs(o["offset_s"]) < 0.1 and o["ci95_s"][0] <= 0 <= o["ci95_s"][1]
    assert o["error_after_m"] <= o["error_before_m"]
