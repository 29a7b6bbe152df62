"""The paper's published numbers (Tables 1 and 2, ADD(-S) at 0.1 d in %) and the claims the book
tests against them. The only place in the library where the paper's numbers are written.
"""

from __future__ import annotations

from typing import Any, NamedTuple

__all__ = ["PAPER", "SYMMETRIC", "Claim", "CLAIMS", "OBJECTS_TABLE1", "OBJECTS_TABLE2"]

OBJECTS_TABLE1 = ("ape", "can", "cat", "driller", "duck", "eggbox", "glue", "holepuncher")
OBJECTS_TABLE2 = ("can", "driller", "duck", "glue", "holepuncher")
SYMMETRIC = ("eggbox", "glue")  # ADD-S, the tables' * superscript


def _cols(names, objects, *columns):
    return {n: dict(zip(objects, col)) for n, col in zip(names, columns)}


#: Numbers published in the paper (ADD(-S) at 0.1 d, %), copied verbatim. Do not modify.
PAPER: dict[str, Any] = {
    "source": "Gupta et al., End-to-End Differentiable 6DoF Object Pose Estimation with Local and "
              "Global Constraints: Table 1 (Part I Occlusion LINEMOD, Part II LINEMOD), Table 2",
    "metric": "ADD0.1d recall in %, ADD-S for eggbox and glue",
    "table1": {
        "occluded": {
            "values": _cols(("PVNet", "DPVR", "SSPE", "SSPE-r", "SSPE-ours"), OBJECTS_TABLE1,
                            (15.8, 63.3, 16.7, 65.7, 25.2, 50.2, 49.6, 39.7),
                            (19.2, 69.8, 21.1, 71.6, 34.3, 47.3, 39.7, 45.3),
                            (19.2, 65.1, 18.9, 69.0, 25.3, 52.0, 51.4, 45.6),
                            (20.8, 78.4, 18.2, 73.8, 33.1, 46.0, 49.2, 53.5),
                            (18.8, 79.3, 17.5, 76.4, 34.4, 44.6, 53.2, 54.7)),
            "average": {"PVNet": 40.8, "DPVR": 43.5, "SSPE": 43.3, "SSPE-r": 46.6, "SSPE-ours": 47.4},
        },
        "linemod": {
            "values": _cols(("PVNet", "DPVR", "SSPE-r", "SSPE-ours"), OBJECTS_TABLE1,
                            (43.6, 95.5, 79.3, 96.4, 52.6, 99.2, 95.7, 81.9),
                            (69.1, 98.5, 83.1, 99.0, 63.5, 100.0, 98.0, 88.2),
                            (66.7, 95.8, 84.1, 98.4, 60.4, 99.7, 90.4, 85.3),
                            (52.5, 99.2, 88.5, 98.8, 68.7, 100.0, 98.5, 88.1)),
            "average": {"PVNet": 80.5, "DPVR": 87.4, "SSPE-r": 85.1, "SSPE-ours": 86.8},
        },
        "notes": ["No method with pose refinement is compared.",
                  "SSPE-r is the authors' reimplementation of SSPE (its training code is not public)."],
    },
    "table2": {
        "values": _cols(("SSPE-m", "SSPE-r", "SSPE-rp", "SSPE-lc", "SSPE-ours"), OBJECTS_TABLE2,
                        (71.9, 62.4, 28.8, 51.3, 44.7), (78.4, 73.8, 33.1, 49.2, 53.5),
                        (79.5, 75.5, 32.3, 53.6, 51.1), (77.6, 76.1, 32.3, 55.9, 52.7),
                        (79.3, 76.4, 34.4, 53.2, 54.7)),
        "average": {"SSPE-m": 51.8, "SSPE-r": 57.6, "SSPE-rp": 58.4, "SSPE-lc": 58.9, "SSPE-ours": 59.6},
        "dataset": "Occlusion LINEMOD",
    },
    "claims": {
        "lmo_gain_over_previous_best_percent": 9,  # relative: 47.4 / 43.5 (DPVR) - 1 = 8.97 %
        "lmo_previous_best": "DPVR",
        "masking_gain_points": 5.8,  # Table 2: SSPE-r - SSPE-m average, 30-90 % vs 10-30 % erasing
        "lmo_objects_best_of_8": 5,
        "lm_objects_best_of_8": 5,  # counting eggbox's tie with DPVR at 100.0
    },
    # Every published average is the mean of its column's per-object numbers rounded to one
    # decimal (largest gap 0.0375: Part I DPVR 43.5375 -> 43.5, SSPE-ours 47.3625 -> 47.4).
    "rounding_tolerance": 0.05,
}


class Claim(NamedTuple):
    """One comparison the paper's text makes: ``better`` beats ``worse`` on ``part`` (``"occluded"``
    or ``"linemod"``) by ``paper_effect`` recall points in the paper's tables; ``cost_part`` names
    the other part on which the claims table also reports the difference (what the change costs there)."""

    name: str
    better: str
    worse: str
    part: str
    paper_effect: float | None
    cost_part: str | None = None


_T2 = PAPER["table2"]["average"]
_T1 = PAPER["table1"]
#: The comparisons of the paper's Section 3.3 (Tables 1 and 2 and the text about them).
CLAIMS = (
    Claim("pairs beat single vectors", "SSPE-lc", "SSPE-rp", "occluded", round(_T2["SSPE-lc"] - _T2["SSPE-rp"], 1)),
    Claim("pairs beat SSPE-r's max-pooled single vectors", "SSPE-lc", "SSPE-r", "occluded",
          round(_T2["SSPE-lc"] - _T2["SSPE-r"], 1)),
    Claim("the triplet term helps", "SSPE-ours", "SSPE-lc", "occluded", round(_T2["SSPE-ours"] - _T2["SSPE-lc"], 1)),
    Claim("stronger masking helps", "SSPE-r", "SSPE-m", "occluded", PAPER["claims"]["masking_gain_points"],
          cost_part="linemod"),
    Claim("ours beats SSPE-r on the occluded set", "SSPE-ours", "SSPE-r", "occluded",
          round(_T1["occluded"]["average"]["SSPE-ours"] - _T1["occluded"]["average"]["SSPE-r"], 1)),
    Claim("ours beats SSPE-r on LINEMOD", "SSPE-ours", "SSPE-r", "linemod",
          round(_T1["linemod"]["average"]["SSPE-ours"] - _T1["linemod"]["average"]["SSPE-r"], 1)),
    Claim("ours beats two-stage PVNet on the occluded set", "SSPE-ours", "PVNet", "occluded",
          round(_T1["occluded"]["average"]["SSPE-ours"] - _T1["occluded"]["average"]["PVNet"], 1)),
)
