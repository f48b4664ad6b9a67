"""The one table renderer of the reports and the pages, and the cells that hold scores.

Every table of `report` and of the generated sections is `table(header, rows)`: a header row, the rule, one line
per row, cells joined by " | ". A score over seeds is one cell, "mean (min)"; `score_cell` adds the certified
score only where the reference's bracket is open by more than `WIDE_GAP`, marked with `WIDE_MARK` (the legend,
`SCORE_LEGEND`, says so under every table that has such cells).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

# Above this gap (upper - lower) / upper the normalised score (against the best flights found) and the certified
# one (against the proven upper bound) differ in the third digit: such a cell shows both, marked.
WIDE_GAP = 1e-3
WIDE_MARK = "†"
SCORE_LEGEND = (f"Each score: normalised (learned - random) / (lower - random), mean (min) over the seeds; "
                f"{WIDE_MARK} where the reference's bracket is open by more than {100 * WIDE_GAP:g} %: then also "
                "the certified score, (learned - random) / (upper - random), after the mark.")


def table(header: Sequence[str], rows: Iterable[Sequence]) -> str:
    """A markdown table: the header, its rule and one line per row (cells as str())."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(map(str, row)) + " |" for row in rows]
    return "\n".join(lines)


def mean_min(scores) -> str:
    """Scores over seeds as "mean (min)", "-" without any; 3 digits, so that 0.947 does not read as 0.95."""
    if not len(scores):
        return "-"
    scores = np.asarray(scores, dtype=float)
    return f"{scores.mean():.3f} ({scores.min():.3f})"


def mean_std(values, fmt="{:.3f}") -> str:
    """"mean ± standard deviation" over seeds (the value alone for one seed)."""
    v = np.asarray(values, dtype=float)
    if len(v) == 1:
        return fmt.format(v[0])
    return fmt.format(v.mean()) + " ± " + fmt.format(v.std(ddof=1))


def wide(gap: float) -> bool:
    """Whether a bracket of this gap is open enough for the certified score to differ from the normalised one."""
    return gap > WIDE_GAP


def score_cell(normalised, certified, gap: float) -> str:
    """One cell per learner: the normalised score's "mean (min)"; where the bracket is wide, the certified
    score's after the mark."""
    cell = mean_min(normalised)
    return cell + (f" {WIDE_MARK} {mean_min(certified)}" if wide(gap) and len(certified) else "")
