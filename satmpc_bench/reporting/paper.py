"""The paper's published numbers (Dyrska, Mitze, Moennigmann, Tables 1-5 and Sec. 5 of
``accelerated-nmpc-saturation.tex``), as the report sets them beside ours.

Means are given to the digits the paper prints; ``None`` where the paper gives no value.
"""

from __future__ import annotations

from typing import Any


def _paper_table(
    cost: tuple[float, float, float], nlp: tuple[float, float, float], n: int | None
) -> dict[str, Any]:
    return {
        "n": n,
        "n_removed": 0 if n is not None else None,
        "cost_classic": cost[0],
        "cost_reuse": cost[1],
        "cost_change_pct": cost[2],
        "nlp_classic": nlp[0],
        "nlp_reuse": nlp[1],
        "nlp_saving_pct": nlp[2],
    }


# Dyrska, Mitze, Moennigmann, "Accelerated Nonlinear Model Predictive Control by
# Exploiting Saturation", Section 4: Table 1 (distribution of u(0)), Tables 2-5 (mean
# cost and mean number of solved NLPs, classic vs. "here"), and the text's 10.38 %
# overall saving. Nominal n is Table 1's share of the 5000 samples (12.5 % -> 625,
# 28.18 % -> 1409; 625 + 1409 = 2034, the disturbed study's size). The paper does not
# split its 7 removed disturbed trajectories (of 2034) between Tables 4 and 5.
PAPER: dict[str, Any] = {
    "distribution": {
        "lower_pct": 12.5,
        "upper_pct": 28.18,
        "other_pct": 59.32,
        "n_feasible": 5000,
        "n_draws": None,
    },
    "tables": {
        "lower/nominal": _paper_table((0.377, 0.386, 2.3873), (12.8688, 10.6752, 17.033), 625),
        "upper/nominal": _paper_table((0.4407, 0.442, 0.295), (12.1001, 8.5578, 29.275), 1409),
        "lower/disturbed": _paper_table((0.3799, 0.3892, 2.3895), (13.0516, 10.8806, 16.634), None),
        "upper/disturbed": _paper_table((0.4425, 0.4438, 0.2929), (12.2011, 8.6468, 29.131), None),
    },
    "overall": {"nlp_saving_pct": 10.38, "nlp_saving_total_pct": None},
    "disturbed_removed": {"removed": 7, "of": 2034},
}

PAPER_NOTES = (
    "Paper Table 2's 17.033 % does not follow from its own means "
    "(12.8688 -> 10.6752 is 17.046 %); Table 4's 2.3895 % neither "
    "(0.3799 -> 0.3892 is 2.448 %). The other percentages agree with their means.",
    "nlp_saving_pct is the paper's overall figure: share(lower) x saving(lower) + "
    "share(upper) x saving(upper) (0.125 x 17.033 + 0.2818 x 29.275 = 10.38). "
    "nlp_saving_total_pct is NLPs saved / classic NLPs over all feasible samples.",
)
