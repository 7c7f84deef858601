"""The paper's numbers (its Tables I and II, Isaac Lab physics), the one home of them in
code; docs/task.md shows the same numbers to a reader and tests/test_repository.py holds
the two equal."""

from __future__ import annotations

from typing import Optional

from .. import results

_key = results.RowKey.of
ANY_CAP = "any"  # a paper row of a cap the paper does not give: it matches our row at any cap
PAPER_T1 = {  # row key -> (SR, SE mm, CONT s, CLIT s); RL rows as (mean, std)
    _key("rl", "full", None)._replace(cap=ANY_CAP): ((100, 0), (1.290, 0.535), (1.702, 0.117), (1.383, 0.027)),
    _key("pid", "pid", 0.1): (100, 1.919, 2.623, 2.622),
    _key("pid", "pid", 0.3): (61, 9.548, 3.508, 1.107),
    _key("pid", "pid", 0.5): (14, 30.275, 9.977, 0.952),
}
PAPER_T2 = {
    _key("rl", "pid", 0.1): ((90.360, 17.960), (5.709, 1.566), (2.038, 0.342), (1.869, 0.084)),
    _key("rl", "pid", 0.3): ((36.040, 14.702), (20.447, 11.361), (9.697, 0.321), (1.709, 0.060)),
    _key("rl", "pid", 0.5): ((7.120, 2.881), (117.454, 41.578), (9.966, 0.035), (1.617, 0.097)),
    _key("rl", "pid", None): ((2.120, 0.801), (257.910, 33.050), (10.011, 0.004), (1.733, 0.192)),
}


def paper_name(key: results.RowKey) -> str:
    """How docs/task.md names a paper row: its label, without the cap where it has none."""
    if key.cap != ANY_CAP:
        return key.label
    return key._replace(cap=None).label.rsplit(", ", 1)[0]


def paper_key(row: dict, paper: dict) -> Optional[results.RowKey]:
    """The paper's row for ours: the same key, or the same at any cap (ANY_CAP)."""
    key = results.row_key(row)
    return next((k for k in (key, key._replace(cap=ANY_CAP)) if k in paper), None)
