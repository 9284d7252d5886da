"""Reference bodies as they come (issue 40): a person whose camera track restarted under a
new id, joined onto one tag in time order, and tags sitting at a lever arm from a
motion-capture body's centre, compared with their own point of the body. The expected
errors are computed here from the simulated geometry."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rtls_eval.engine.evaluate import evaluate
from rtls_eval.exceptions import InputError
from rtls_eval.io.tum import tum_lines


def body_path(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A body walking a circle of 3 m radius, facing along its path."""
    u = 2 * np.pi * (t - t[0]) / 40.0
    return 5 + 3 * np.cos(u), 5 + 3 * np.sin(u), u + np.pi / 2


def write_manifest(tmp_path: Path, reference: str, extra: str = "") -> Path:
    p = tmp_path / "campaign.toml"
    p.write_text('[sources.uwb]\nsystem = "uwb"\nformat = "csv"\npath = "uwb.csv"\n'
                 'columns = { t_s = "t", id = "tag", x_m = "x", y_m = "y" }\n'
                 f'[[mobile]]\nname = "walk"\nsource = "uwb"\nmin_error_m = 0.001\n'
                 f'reference = {reference}\n{extra}')
    return p


def test_a_restarted_track_is_joined_onto_one_tag(tmp_path):
    rng = np.random.default_rng(3)
    t = 1000 + np.arange(0, 40, 0.1)
    x, y, _ = body_path(t)
    first = t < 19.95 + 1000
    ref = pd.DataFrame({"t": t, "x": x, "y": y,
                        "person": np.where(first, "27966", "27984")})
    ref = ref[(t < 1019.5) | (t > 1020.5)]  # the track is lost for a second
    ref.to_csv(tmp_path / "ref.csv", index=False)
    ts = 1000.05 + np.arange(0, 39.8, 0.2)
    ux, uy, _ = body_path(np.r_[1000.0, ts])
    err = rng.normal(0, 0.1, (ts.size, 2))
    pd.DataFrame({"t": ts, "tag": "0x6733", "x": ux[1:] + err[:, 0],
                  "y": uy[1:] + err[:, 1]}).to_csv(tmp_path / "uwb.csv", index=False)
    ref_table = ('{ path = "ref.csv", columns = { t_s = "t", x_m = "x", y_m = "y", '
                 'id = "person" } }')
    m = write_manifest(tmp_path, ref_table, 'match = { "0x6733" = ["27984", "27966"] }\n'
                       'max_gap_s = 0.5\n')
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = evaluate(m, models=False)["walk"]
    # every sample within a body's span is compared; those in the lost second are gaps
    before, after = ref["t"][ref["t"] < 1020].max(), ref["t"][ref["t"] > 1020].min()
    covered = (ts >= ref["t"].min()) & ~((ts > before) & (ts < after))
    assert r.n == int(covered.sum())
    assert r.configuration.match == {"0x6733": "27966+27984"}
    # against one body only, the other body's span would not be compared
    m = write_manifest(tmp_path, ref_table, 'match = { "0x6733" = "27966" }\n'
                       'max_gap_s = 0.5\n')
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        one = evaluate(m, models=False)["walk"]
    assert one.n < r.n / 2 + 5
    # bodies overlapping in time cannot be one person
    ref.assign(person=np.where(ref["t"] < 1025, "27966", "27984")).to_csv(
        tmp_path / "ref.csv", index=False)
    pd.concat([ref.assign(person="27966"), ref[ref["t"] > 1030].assign(person="27984")]
              ).sort_values("t").to_csv(tmp_path / "ref.csv", index=False)
    m = write_manifest(tmp_path, ref_table, 'match = { "0x6733" = ["27966", "27984"] }\n')
    with pytest.raises(InputError, match=r"'27966' and '27984' of '0x6733', but they "
                                         r"overlap in time"):
        evaluate(m, models=False)


@pytest.mark.parametrize("heading", ["yaw", "quaternion"])
def test_tags_at_a_lever_arm_are_compared_with_their_point_of_the_body(tmp_path, heading):
    """Two tags on a trolley, 0.4 m ahead and 0.3 m to the left of its centre: with the
    lever arms every tag's error is its own noise; without, the arm adds to it."""
    rng = np.random.default_rng(8)
    t = 1000 + np.arange(0, 40, 0.01)
    x, y, yaw = body_path(t)
    arms = {"T1": (0.4, 0.0), "T2": (0.0, 0.3)}
    if heading == "yaw":
        pd.DataFrame({"t": t, "x": x, "y": y, "yaw": yaw}).to_csv(tmp_path / "ref.csv",
                                                                  index=False)
        ref_table = ('{ path = "ref.csv", columns = { t_s = "t", x_m = "x", y_m = "y", '
                     'yaw_rad = "yaw" }')
    else:
        q = np.c_[np.zeros((t.size, 2)), np.sin(yaw / 2), np.cos(yaw / 2)]
        (tmp_path / "ref.tum").write_text(tum_lines(t, np.c_[x, y, np.zeros(t.size)], q))
        ref_table = '{ path = "ref.tum", format = "tum"'
    rows = []
    ts = 1000.05 + np.arange(0, 39.5, 0.1)
    bx, by, byaw = body_path(np.r_[1000.0, ts])
    for tag, (dx, dy) in arms.items():
        px = bx[1:] + np.cos(byaw[1:]) * dx - np.sin(byaw[1:]) * dy
        py = by[1:] + np.sin(byaw[1:]) * dx + np.cos(byaw[1:]) * dy
        e = rng.normal(0, 0.05, (ts.size, 2))
        rows.append(pd.DataFrame({"t": ts, "tag": tag, "x": px + e[:, 0], "y": py + e[:, 1]}))
    pd.concat(rows).sort_values("t").to_csv(tmp_path / "uwb.csv", index=False)
    arm_table = ', lever_arm_m = { T1 = [0.4, 0.0, 0.0], T2 = [0.0, 0.3] } }'
    m = write_manifest(tmp_path, ref_table + arm_table, "pool_ids = true\n")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = evaluate(m, models=False)["walk"]
    noise = np.sqrt(np.pi / 2) * 0.05  # the mean of a Rayleigh error of sd 5 cm per axis
    assert r.n == 2 * ts.size
    assert r.stats.mean == pytest.approx(noise, rel=0.12)
    m = write_manifest(tmp_path, ref_table + " }", "pool_ids = true\n")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plain = evaluate(m, models=False)["walk"]
    assert plain.stats.mean > 0.25  # the arms (0.4 and 0.3 m) dominate
    if heading == "yaw":
        pd.DataFrame({"t": t, "x": x, "y": y}).to_csv(tmp_path / "ref.csv", index=False)
        m = write_manifest(tmp_path, '{ path = "ref.csv", columns = { t_s = "t", x_m = "x", '
                           'y_m = "y" }' + arm_table, "pool_ids = true\n")
        with pytest.raises(InputError, match="lever_arm_m needs the body's heading"):
            evaluate(m, models=False)
