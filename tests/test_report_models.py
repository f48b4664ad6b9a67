"""report.models_table: the model extensions (interference, moving users) beside their orthogonal configs."""

import pytest

from uavbs_marl import report
from uavbs_marl.plans import GOAL


def test_mean_distance_counts_the_flight_after_the_start():
    traj = {"uav_0": [[0, 0], [0, 1], [0, 2]], "uav_1": [[1, 0], [3, 1], [0, 6]]}
    assert report.mean_distance(traj) == pytest.approx((3.0 + 4.0) / 2)  # t = 1, 2; t = 0 left out


def _row(config, learner, seed, score, links="orthogonal", moving=False, gap=0.0):
    traj = {"uav_0": [[0, 0], [0, 0]], "uav_1": [[1, 0], [0, 2]]}
    return {"config": config, "n": 2, "learner": learner, "variant": GOAL, "seed": seed, "links": links,
            "moving": moving, "summary": {"normalised_score": score, "certified_score": score - 0.01, "trajectory": traj},
            "reference": {"lower": 1.5, "upper": 1.5, "gap": gap, "trajectory": traj}}


def test_models_table_pairs_shared_configs_with_their_orthogonal_ones_and_adds_moving_users():
    rows = [_row("paper_n2", "tabular", s, 0.9 + s / 100) for s in range(3)]
    rows += [_row("paper_n2_shared", "tabular", s, 0.8, links="shared") for s in range(3)]
    rows += [_row("street_n2", "qmix", 0, 0.7, moving=True, gap=0.002)]  # a bracket open by 0.2 %
    rows += [_row("clusters_n2", "tabular", 0, 0.5)]  # no shared twin, standing users: not a model extension
    lines = report.models_table(rows).splitlines()
    assert [line.split(" | ")[0].strip("| ") for line in lines[2:]] == ["paper_n2", "paper_n2_shared", "street_n2"]
    assert "tabular: score (min), distance" in lines[0] and "qmix: score (min), distance" in lines[0]
    paper, shared, street = lines[2:]
    # one score per cell where the bracket is closed: the certified score cannot differ at three digits
    assert "| orthogonal | standing | 1.5000 | exact | 2.00 | 0.910 (0.900), 2.0 | - |" in paper
    assert "| shared | standing |" in shared and "| 0.800 (0.800), 2.0 |" in shared
    # a bracket open by more than 0.1 %: the certified score after the mark; one seed of the goal's three: said
    assert "| moving |" in street and street.endswith("| - | 0.700 (0.700) † 0.690 (0.690), 1 of 3 seeds, 2.0 |")
    assert report.models_table([_row("clusters_n2", "tabular", 0, 0.5)]) == ""


def test_a_score_cell_gives_the_certified_score_only_where_the_bracket_is_open_by_more_than_a_tenth_of_a_percent():
    from uavbs_marl.reporting.markdown import SCORE_LEGEND, WIDE_MARK, score_cell

    assert score_cell([0.9, 0.95], [0.89, 0.94], 0.0009) == "0.925 (0.900)"  # the two cannot differ at 3 digits
    assert score_cell([0.9, 0.95], [0.89, 0.94], 0.0011) == "0.925 (0.900) † 0.915 (0.890)"
    assert WIDE_MARK == "†" and "0.1 %" in SCORE_LEGEND and "certified" in SCORE_LEGEND
