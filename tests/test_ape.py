"""Two trajectories without a manifest (issue 40): ``rtls_eval.compare`` and
``rtls-eval ape`` on arrays, DataFrames, TUM, KITTI and EuRoC files; the errors equal an
independent numpy interpolation, the alignment an in-test Kabsch-Umeyama solve, and the
command the ``rtls-eval fit`` of the equivalent manifest."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

import rtls_eval
from conftest import run_cli
from rtls_eval.exceptions import InputError
from rtls_eval.io.poses import read_euroc_table, read_kitti_table
from rtls_eval.io.tum import tum_lines

DATA = Path(__file__).parent / "data"


def loop(t: np.ndarray) -> np.ndarray:
    return np.c_[5 + 3 * np.cos(t / 10), 5 + 2 * np.sin(t / 7)]


def numpy_errors(ref: np.ndarray, est: np.ndarray) -> np.ndarray:
    """The 2D errors of ``est`` (t, x, y) against ``ref`` (t, x, y) interpolated linearly."""
    rx = np.interp(est[:, 0], ref[:, 0], ref[:, 1])
    ry = np.interp(est[:, 0], ref[:, 0], ref[:, 2])
    return np.hypot(est[:, 1] - rx, est[:, 2] - ry)


def test_compare_arrays_equals_numpy_interpolation():
    rng = np.random.default_rng(1)
    t = np.arange(0, 120, 0.05)
    ref = np.c_[t, loop(t)]
    te = np.arange(0.02, 119.9, 0.1)
    est = np.c_[te, loop(te) + rng.normal(0, 0.05, (te.size, 2))]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = rtls_eval.compare(ref, est, bootstrap=0)["ape"]
        frame = rtls_eval.compare(pd.DataFrame(ref, columns=["t_s", "x_m", "y_m"]),
                                  pd.DataFrame(est, columns=["t_s", "x_m", "y_m"]),
                                  models=False)["ape"]
    e = numpy_errors(ref, est)
    assert r.n == te.size == frame.n
    np.testing.assert_allclose(np.sort(r.errors.series()), np.sort(e), rtol=1e-9, atol=1e-12)
    assert r.stats.mean == pytest.approx(e.mean()) == frame.stats.mean
    assert r.gamma is not None and r.gamma.shape > 1


def kabsch_2d(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rotation and translation taking ``src`` onto ``dst`` in least squares."""
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    u, _, vt = np.linalg.svd((dst - md).T @ (src - ms))
    d = np.sign(np.linalg.det(u @ vt))
    rot = u @ np.diag([1, d]) @ vt
    return rot, md - rot @ ms


def test_se2_alignment_equals_an_independent_kabsch_solve():
    rng = np.random.default_rng(2)
    t = np.arange(0, 120, 0.05)
    ref = np.c_[t, loop(t)]
    te = np.arange(0.02, 119.9, 0.1)
    truth = loop(te)
    c, s = np.cos(0.3), np.sin(0.3)
    moved = (truth - [1.0, 2.0]) @ np.array([[c, -s], [s, c]]).T
    est = np.c_[te, moved + rng.normal(0, 0.03, moved.shape)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = rtls_eval.compare(ref, est, align="se2", models=False)["ape"]
    ref_at = np.c_[np.interp(te, t, ref[:, 1]), np.interp(te, t, ref[:, 2])]
    rot, tr = kabsch_2d(est[:, 1:], ref_at)
    e = np.hypot(*((est[:, 1:] @ rot.T + tr) - ref_at).T)
    assert r.stats.mean == pytest.approx(e.mean(), rel=1e-6)
    assert r.stats.mean < 0.05  # the noise, not the frame


def test_kitti_and_euroc_excerpts_are_read_as_written():
    k = read_kitti_table(DATA / "kitti_poses_excerpt.txt")
    m = np.loadtxt(DATA / "kitti_poses_excerpt.txt").reshape(-1, 3, 4)
    np.testing.assert_array_equal(k["t_s"], np.arange(len(m)))
    np.testing.assert_array_equal(k[["x_m", "y_m", "z_m"]], m[:, :, 3])
    rot = k[[f"r{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3)]].to_numpy().reshape(-1, 3, 3)
    np.testing.assert_array_equal(rot, m[:, :, :3])
    q = Rotation.from_quat(e_quat := read_euroc_table(
        DATA / "euroc_groundtruth_excerpt.csv")[["qx", "qy", "qz", "qw"]].to_numpy())
    np.testing.assert_allclose(q.as_euler("xyz")[:, 2], 0.1 * np.arange(len(e_quat)),
                               atol=1e-5)  # the excerpt turns 0.1 rad about z per pose
    e = read_euroc_table(DATA / "euroc_groundtruth_excerpt.csv")
    lines = [ln.split(",") for ln in (DATA / "euroc_groundtruth_excerpt.csv").read_text()
             .splitlines() if not ln.startswith("#")]
    ns = np.array([int(ln[0]) for ln in lines])
    assert e["t_s"].tolist() == [int(v // 10**9) + (v % 10**9) / 1e9 for v in ns]
    np.testing.assert_array_equal(e["x_m"], [float(ln[1]) for ln in lines])
    np.testing.assert_array_equal(e["qw"], [float(ln[4]) for ln in lines])
    np.testing.assert_array_equal(e["qz"], [float(ln[7]) for ln in lines])
    bad = DATA.parent / "data" / "kitti_poses_excerpt.txt"
    assert bad.exists()


def test_a_short_kitti_line_names_its_line(tmp_path):
    p = tmp_path / "k.txt"
    p.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(InputError, match="12 numbers per line, got 11") as ei:
        read_kitti_table(p)
    assert ei.value.line == 2


def test_ape_equals_fit_of_the_same_manifest_and_reads_kitti(tmp_path, capsys):
    rng = np.random.default_rng(5)
    t = 1000 + np.arange(0, 60, 0.05)
    xy = loop(t)
    (tmp_path / "ref.tum").write_text(tum_lines(t, np.c_[xy, np.zeros(t.size)]))
    te = t[::3] + 0.01
    e = loop(te) + rng.normal(0, 0.04, (te.size, 2))
    (tmp_path / "est.tum").write_text(tum_lines(te, np.c_[e, np.zeros(te.size)]))
    assert run_cli(["ape", str(tmp_path / "ref.tum"), str(tmp_path / "est.tum"), "--json",
                    "--bootstrap", "200", "-o", str(tmp_path / "out")]) == 0
    doc = json.loads(capsys.readouterr().out)
    (tmp_path / "campaign.toml").write_text(
        '[sources.estimate]\nsystem = "estimate"\nformat = "tum"\npath = "est.tum"\n'
        '[[mobile]]\nname = "ape"\nsource = "estimate"\n'
        'reference = { path = "ref.tum", format = "tum" }\n')
    assert run_cli(["fit", str(tmp_path / "campaign.toml"), "--json", "--bootstrap", "200",
                    "--no-figures", "-o", str(tmp_path / "fit")]) == 0
    fit = json.loads(capsys.readouterr().out)
    a, b = doc["configurations"][0], fit["configurations"][0]
    assert a["name"] == b["name"] == "ape"
    assert a["n"] == b["n"] and a["stats_m"] == b["stats_m"] and a["gamma"] == b["gamma"]
    assert (tmp_path / "out" / "results.json").is_file()
    # KITTI: the ground in x-z, one pose per 0.1 s
    def kitti(xz: np.ndarray) -> str:
        return "\n".join(" ".join(f"{v:.9e}" for v in (1, 0, 0, x, 0, 1, 0, 1.5, 0, 0, 1, z))
                         for x, z in xz) + "\n"
    tk = np.arange(0, 300) * 0.1
    (tmp_path / "ref.txt").write_text(kitti(loop(tk)))
    (tmp_path / "est.txt").write_text(kitti(loop(tk) + np.array([0.03, -0.04])))
    assert run_cli(["ape", str(tmp_path / "ref.txt"), str(tmp_path / "est.txt"), "-f",
                    "kitti", "--time-unit", "0.1", "--plane", "xz", "--no-models",
                    "--json"]) == 0
    k = json.loads(capsys.readouterr().out)["configurations"][0]
    assert k["n"] == tk.size and k["stats_m"]["mean"] == pytest.approx(0.05, abs=1e-6)
    assert run_cli(["ape", str(tmp_path / "ref.txt"), str(tmp_path / "est.txt"), "-f",
                    "bogus"]) == 1


def test_tum_single_spaced_files_read_fast_and_the_same(tmp_path):
    """evo's single-spaced TUM files go through pyarrow's reader; any other layout through
    the general one: the values are the same to the bit, and what only the general reader
    accepts (runs of spaces, tabs, comments further down, 4-number lines among 8) still
    reads, while a damaged line is still named."""
    from rtls_eval.exceptions import InputError
    from rtls_eval.io import tum

    rng = np.random.default_rng(3)
    t = 1.7e9 + np.arange(2000) / 100
    text = tum.tum_lines(t, rng.normal(0, 10, (t.size, 3)), rng.normal(0, 1, (t.size, 4)))
    fast = tmp_path / "fast.tum"
    fast.write_text(text)
    calls = []
    real = tum._read_single_spaced

    def spy(*a):
        out = real(*a)
        calls.append(out is not None)
        return out

    mp = pytest.MonkeyPatch()
    mp.setattr(tum, "_read_single_spaced", spy)
    try:
        a = tum.read_tum_table(fast)
        lines = text.splitlines()
        variants = {
            "spaces": text.replace(" ", "  "),
            "tabs": text.replace(" ", "\t"),
            "comment_later": "\n".join([*lines[:500], "# a note", *lines[500:]]) + "\n",
            "four_numbers": "\n".join([*lines[:10], " ".join(lines[10].split()[:4]),
                                       *lines[11:]]) + "\n",
        }
        for name, body in variants.items():
            f = tmp_path / f"{name}.tum"
            f.write_text(body)
            b = tum.read_tum_table(f)
            for c in ("t_s", "x_m", "y_m", "z_m"):
                np.testing.assert_array_equal(b[c].to_numpy(), a[c].to_numpy(), err_msg=name)
        assert calls == [True, False, False, False, False]
        bad = tmp_path / "bad.tum"
        bad.write_text("\n".join([*lines[:20], "1.0 2.0 x 4.0 0 0 0 1", *lines[20:]]) + "\n")
        with pytest.raises(InputError, match=r":21, field 'y_m': non-numeric value 'x'"):
            tum.read_tum_table(bad)
    finally:
        mp.undo()
