"""A scenario option added after a checkpoint was written, at its default, is no difference: the checkpoint loads
(the shipped policies in results/ were written before channel, los_preset and family.line_of_sight existed). The
same key at another value, or any other difference, is still refused."""

from uavbs_marl import checkpoint
from uavbs_marl.envs.families import Family  # (importing it registers the scenario's and the family's comparers)
from uavbs_marl.envs.scenario import Scenario
from uavbs_marl.validation import absent_values

NEW_SCENARIO_KEYS = ("channel", "los_preset")


def test_a_scenario_key_added_since_at_its_default_is_no_difference():
    now = Scenario.paper().to_dict()
    old = {k: v for k, v in now.items() if k not in NEW_SCENARIO_KEYS}
    assert absent_values(Scenario)["channel"] == "deterministic" == now["channel"]
    assert checkpoint.signature_diff({"scenario": now, "cfg": 1}, {"scenario": old, "cfg": 1}) == []
    assert checkpoint._same_table("scenario", old, now) and checkpoint._same_table("scenario", now, old)
    other = {**now, "channel": "al_hourani"}
    assert checkpoint.signature_diff({"scenario": other}, {"scenario": old}) == ["scenario"]
    assert not checkpoint._same_table("scenario", old, other)
    assert checkpoint.signature_diff({"scenario": now, "cfg": 1}, {"scenario": old, "cfg": 2}) == ["cfg"]
    assert checkpoint.signature_diff({"scenario": {**now, "width": 9}}, {"scenario": old}) == ["scenario"]


def test_a_family_key_added_since_at_its_default_is_no_difference_in_the_signature_and_the_scenario_table():
    fam = {"kind": "uniform", "users": [2, 4], "obstacles": [0, 2]}
    now = {**fam, "line_of_sight": absent_values(Family)["line_of_sight"]}
    assert now["line_of_sight"] == "buildings"
    assert checkpoint.signature_diff({"family": now}, {"family": fam}) == []
    assert checkpoint.signature_diff({"family": {**now, "line_of_sight": "statistical"}}, {"family": fam}) == ["family"]
    assert checkpoint._same_table("scenario", {"family": fam, "flight_time": 50},
                                  {"family": now, "flight_time": 50, "channel": "deterministic"})
    assert not checkpoint._same_table("scenario", {"family": fam}, {"family": {**now, "users": [2, 5]}})
