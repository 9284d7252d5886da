"""P410 RcmRangeInfo logs -> ranging rounds."""

from __future__ import annotations

import numpy as np
import pytest

from rtls_eval.exceptions import InputError
from rtls_eval.io.p410 import FIELDS, read_p410_rounds, read_range_info
from rtls_eval.lgv import locate

HEADER = ", ".join(FIELDS)
EXAMPLE = ("1444409248.130, RcmRangeInfo, 1552, 114, 0, 1, 1, 23, 11819, 11819, 11819, 55, 55, "
           "58, -1, 173, PCF, 8, 8, 248, 8690, 42473, 1154107")


def line(t, responder, status, mm, vpeak):
    f = EXAMPLE.split(", ")
    f[0], f[3], f[4], f[8], f[20] = f"{t:.3f}", str(responder), str(status), str(mm), str(vpeak)
    return ", ".join(f)


def test_the_documented_example_line(tmp_path):
    p = tmp_path / "an0.log"
    p.write_text(HEADER + "\n" + EXAMPLE + "\n1444409248.2, RcmDataInfo, 1, 2, 3\n")
    df, counts = read_range_info(p)
    assert len(df) == 1
    r = df.iloc[0]
    assert (r.t_s, r.responder, r.status, r.range_m, r.vpeak) == (1444409248.130, 114, 0,
                                                                   11.819, 8690.0)
    assert counts["skipped:RcmDataInfo"] == 1


def test_rounds_from_three_logs(tmp_path):
    u = np.array([-2.0, 3.0])
    an = {"AN0": np.array([0.0, 2.0]), "AN1": np.array([-0.5, 0.0]), "AN2": np.array([0.5, 0.0])}
    mm = {k: round(float(np.linalg.norm(u - v)) * 1000) for k, v in an.items()}
    t0 = 1444409248.0
    logs = {}
    for k, off in (("AN0", 0.0), ("AN1", 0.03), ("AN2", 0.06)):
        lines = [HEADER]
        for j in range(5):
            status = 1 if (k == "AN2" and j == 3) else 0
            vp = 9000 if k != "AN2" else 4000
            lines.append(line(t0 + 0.08 * j + off, 114, status, mm[k], vp))
        if k == "AN1":
            lines.append(line(t0 + 5.0, 114, 0, 1000, 9000))  # belongs to no round
        lines.append("1444409249.0, RcmEchoedRangeInfo, 1, 2")
        p = tmp_path / f"{k}.log"
        p.write_text("\n".join(lines) + "\n")
        logs[k] = p
    rounds, meta = read_p410_rounds(logs)
    assert len(rounds) == 5
    assert np.isnan(rounds.loc[3, "r2_m"]) and np.isnan(rounds.loc[3, "vpeak2"])
    assert meta.skipped["skipped:RcmEchoedRangeInfo"] == 3
    assert meta.skipped["orphan_AN1"] == 1
    res = locate(rounds[["r0_m", "r1_m", "r2_m"]].to_numpy(),
                 vpeak=rounds[["vpeak0", "vpeak1", "vpeak2"]].to_numpy())
    np.testing.assert_allclose(res.xy, np.tile(u, (5, 1)), atol=0.01)
    assert res.vpeak_dropped.tolist() == [2, 2, 2, 0, 2]  # low vPeak2 -> r2 ignored


def test_single_log_with_requester(tmp_path):
    head = HEADER + ", RequesterId"
    rows = [head]
    for req, mm, off in ((101, 5000, 0.0), (102, 4000, 0.02), (103, 4200, 0.04), (999, 1, 0.05)):
        rows.append(line(1.0 + off, 7, 0, mm, 9000) + f", {req}")
    p = tmp_path / "all.log"
    p.write_text("\n".join(rows) + "\n")
    rounds, meta = read_p410_rounds(p, anchor_ids={"AN0": 101, "AN1": 102, "AN2": 103})
    assert rounds[["r0_m", "r1_m", "r2_m"]].iloc[0].tolist() == [5.0, 4.0, 4.2]
    assert meta.skipped["other_requester"] == 1
    with pytest.raises(InputError, match="anchor_ids"):
        read_p410_rounds(p)


def test_bad_lines(tmp_path):
    p = tmp_path / "bad.log"
    p.write_text(HEADER + "\n" + EXAMPLE.replace("11819, 11819, 11819", "11x19, 11819, 11819")
                 + "\n")
    with pytest.raises(InputError, match=r"bad\.log:2.*PrecisionRangeMm.*'11x19'"):
        read_range_info(p)
    p.write_text(HEADER + "\n1444409248.130, RcmRangeInfo, 1552, 114\n")
    with pytest.raises(InputError, match="4 fields"):
        read_range_info(p)
    with pytest.raises(InputError, match="no log for AN2"):
        read_p410_rounds({"AN0": p, "AN1": p})
