"""LGV-mounted three-anchor UWB localization (Monica & Ferrari, Adv. Intell. Syst. 2020).

Three P410 modules on a laser-guided vehicle act as anchors in the vehicle's own frame:
``s0 = [0, L]`` (front), ``s1 = [-V, 0]`` and ``s2 = [V, 0]`` (back, by the forks). A target
node is located from its three ranges by circle intersection (paper Listing 1 and the
NoS1/NoS2 procedures) or with the vPeak reliability check (Listing 2).
"""

from rtls_eval.lgv.geometry import (
    LGVGeometry,
    circle_intersections,
    circle_line_points,
    find_nearer,
    max_abscissa,
    min_abscissa,
    project_ranges,
    to_local,
    to_world,
)
from rtls_eval.lgv.localizers import BRANCHES, LocateResult, locate, locate_nlls

__all__ = [
    "BRANCHES",
    "LGVGeometry",
    "LocateResult",
    "circle_intersections",
    "circle_line_points",
    "find_nearer",
    "locate",
    "locate_nlls",
    "max_abscissa",
    "min_abscissa",
    "project_ranges",
    "to_local",
    "to_world",
]
