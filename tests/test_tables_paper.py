"""The paper's Tables 4 -> 5 and 3 + 5 -> 6, recomputed with rtls_eval's code."""

from __future__ import annotations

import math

import pytest

from rtls_eval.models.error_model import ErrorModel
from rtls_eval.models.gamma import GammaFit
from rtls_eval.safety import safety_margins

#: Paper Table 4: alpha, beta [cm].
TABLE4 = {"CV static": (8.88, 1.45), "UWB tripod": (2.44, 4.93), "UWB human": (2.20, 8.80),
          "CV mobile": (2.13, 14.58), "UWB mobile": (2.46, 10.34),
          "delta static": (3.01, 5.53), "delta mobile": (3.42, 11.97)}
#: Paper Table 5, "Estimated" rows [cm].
EST_999 = [31, 50, 85, 139, 106, 63, 144]
EST_90 = [19, 23, 37, 60, 48, 30, 71]


def _fit(a: float, b: float) -> GammaFit:
    nan = math.nan
    return GammaFit(a, b, 0, nan, a * b, a * b * b, nan, 2 / math.sqrt(a), nan, nan, nan,
                    nan, nan, nan)


@pytest.mark.parametrize(("cfg", "e999", "e90"),
                         list(zip(TABLE4, EST_999, EST_90, strict=True)))
def test_table5_estimated_from_table4(cfg, e999, e90):
    a, b = TABLE4[cfg]
    f = _fit(a, b)
    q999, q90 = float(f.ppf(0.999)), float(f.ppf(0.9))
    # Within the paper's printed precision (1 cm) ...
    assert abs(q999 - e999) < 1.0 and abs(q90 - e90) < 1.0
    # ... and in fact every printed value is the model quantile rounded *up*.
    assert (math.ceil(q999), math.ceil(q90)) == (e999, e90)
    m = ErrorModel.gamma(a, b)
    assert float(m.ppf(0.999)) == pytest.approx(q999, rel=1e-10)


def test_table6_from_tables_3_and_5_exactly():
    # Table 3 medians and Table 5 experimental percentiles of UWB (human) static and UWB
    # mobile, and Table 3's maxima of the CV-UWB delta, all in cm.
    uwb_static = {99.9: 93, 90.0: 41, 50.0: 19}
    uwb_mobile = {99.9: 79, 90.0: 47, 50.0: 23}
    s = safety_margins(uwb_static, uwb_mobile, 52, 97)
    table6 = {  # paper Table 6 [m]
        "nominal": {"static": {99.9: 0.93, 90.0: 0.41, 50.0: 0.19},
                    "mobile": {99.9: 0.79, 90.0: 0.47, 50.0: 0.23}},
        "hazard": {"static": {99.9: 1.45, 90.0: 0.93, 50.0: 0.71},
                   "mobile": {99.9: 1.76, 90.0: 1.44, 50.0: 1.20}},
    }
    for kind, got in (("nominal", s.nominal), ("hazard", s.hazard)):
        for sc in ("static", "mobile"):
            for lv, want in table6[kind][sc].items():
                assert got[sc][lv] == round(want * 100), (kind, sc, lv)  # exact, in cm
    assert s.thresholds == {"static": 52, "mobile": 97}
    d = s.to_dict()
    assert d["hazard"]["mobile"]["99.9"] == 176 and "rule" in d
