"""A family's table says what its maps are (issue 42, part 5): a key given beside a city's preset overrides the
preset, as documented, and the maps and their digest are the overridden values'; a key the kind draws nothing from
is refused instead of ignored; a refusal names the key the user gave and lists only keys that would be accepted; a
run's config.toml written before overriding existed reads as it ran; a command of one map run on a family config
says which map it flew."""

import json

import pytest

from uavbs_marl import ConfigError
from uavbs_marl.config import config_from_dict, load_config
from uavbs_marl.envs.families import CITY_PRESETS
from uavbs_marl.validation import dump_toml

CITY = {"name": "c", "width": 20, "height": 20, "cell_size": 5.0, "altitude": 20.0, "flight_time": 40,
        "landing": [[0, 0]]}


def city(**family):
    return config_from_dict({"scenario": {**CITY, "family": {"kind": "city", "users": [2, 3], "held_out": 3, **family}},
                             "env": {"observation": "map"}, "train": {"agent": "ippo"}})


def held_out_digest(cfg):
    return cfg.family.digest(cfg.template, cfg.family.held_out_seeds())


def test_a_key_beside_the_preset_overrides_it_and_the_maps_are_its():
    urban = city(preset="urban")
    assert urban.family.city_parameters() == CITY_PRESETS["urban"] == (0.3, 500.0, 15.0)
    tall = city(preset="urban", gamma=40.0)
    assert tall.family.city_parameters() == (0.3, 500.0, 40.0)
    assert held_out_digest(tall) != held_out_digest(urban)  # the heights drawn from gamma = 40
    assert held_out_digest(tall) == held_out_digest(city(alpha=0.3, beta=500.0, gamma=40.0))  # the same city
    sparse = city(preset="urban", alpha=0.2)
    assert sparse.family.city_parameters() == (0.2, 500.0, 15.0)
    assert held_out_digest(sparse) != held_out_digest(urban)
    # the same value as the preset's is no override: still the preset, the same maps
    same = city(preset="urban", alpha=0.3)
    assert same.family.preset == "urban" and held_out_digest(same) == held_out_digest(urban)


def test_an_overridden_preset_round_trips_as_the_city_it_draws(tmp_path):
    for cfg in (city(preset="urban", gamma=40.0), city(preset="suburban"), city(preset="high_rise", beta=200.0)):
        path = tmp_path / "again.toml"
        cfg.save(path)
        again = load_config(path)
        assert again.family == cfg.family and held_out_digest(again) == held_out_digest(cfg)
        assert again.family.city_parameters() == cfg.family.city_parameters()
        table = again.to_dict()["scenario"]["family"]
        assert (table["alpha"], table["beta"], table["gamma"]) == cfg.family.city_parameters()


def test_the_issues_urban_city_with_alpha_09_is_refused_naming_alpha():
    """alpha = 0.9 of 500 buildings a km^2 leaves streets 0.46 cells wide: refused, and the message names the key
    the user gave (not the preset, which alone draws fine)."""
    with pytest.raises(ConfigError) as err:
        city(preset="urban", alpha=0.9)
    assert err.value.field == "scenario.family.alpha" and err.value.value == 0.9 and "streets 0.46" in str(err.value)
    with pytest.raises(ConfigError) as err:
        city(preset="urban", beta=20000.0)  # beta alone, beside the preset
    assert err.value.field == "scenario.family.beta" and err.value.value == 20000.0
    with pytest.raises(ConfigError) as err:
        config_from_dict({"scenario": {**CITY, "cell_size": 40.0, "family": {"kind": "city", "preset": "dense_urban"}}})
    assert err.value.field == "scenario.family.preset" and err.value.value == "dense_urban"


@pytest.mark.parametrize("kind, table, key", [
    ("city", {"obstacles": [3, 5]}, "obstacles"),
    ("city", {"obstacle_height": [5.0, 9.0]}, "obstacle_height"),
    ("city", {"clusters": [2, 2]}, "clusters"),
    ("uniform", {"preset": "urban"}, "preset"),
    ("uniform", {"alpha": 0.5}, "alpha"),
    ("uniform", {"cluster_radius": 3.0}, "cluster_radius"),
    ("clusters", {"gamma": 30.0}, "gamma"),
])
def test_a_key_the_kind_does_not_draw_from_is_refused_not_ignored(kind, table, key):
    with pytest.raises(ConfigError) as err:
        config_from_dict({"scenario": {**CITY, "family": {"kind": kind, **table}}})
    msg = str(err.value)
    assert err.value.field == f"scenario.family.{key}" and f"kind = {kind!r}" in msg and "ignored" in msg
    allowed = msg.split(f"the keys of a {kind} family: ")[1].split(", ")
    assert key not in allowed and "users" in allowed and "kind" not in allowed
    for other in allowed:  # every key listed as allowed is accepted at its default
        config_from_dict({"scenario": {**CITY, "family": {"kind": kind, other: _default(other)}}})


def _default(key):
    from dataclasses import fields

    from uavbs_marl.envs.families import Family

    value = next(f.default for f in fields(Family) if f.name == key)
    return list(value) if isinstance(value, tuple) else value


def test_keys_at_their_defaults_are_what_a_run_writes_and_are_accepted():
    every = {k: _default(k) for k in ("obstacles", "obstacle_side", "obstacle_height", "clusters", "cluster_radius",
                                      "alpha", "beta", "gamma")}
    config_from_dict({"scenario": {**CITY, "family": {"kind": "city", **every}}})
    config_from_dict({"scenario": {**CITY, "family": {"kind": "uniform", "preset": "", **every}}})


def test_a_run_config_written_before_overrides_reads_as_its_preset(tmp_path):
    """Before, the project wrote a preset's family with the default alpha, beta and gamma beside it (0.3, 500, 15),
    which the preset replaced: a run of "suburban" read back must still be the suburban city it trained on."""
    run = tmp_path / "run"
    run.mkdir()
    suburban = city(preset="suburban")
    data = suburban.to_dict()
    data["scenario"]["family"].update(alpha=0.3, beta=500.0, gamma=15.0)  # as the old writer wrote it
    (run / "config.toml").write_text(dump_toml(data))
    (run / "summary.json").write_text("{}")
    old = load_config(run / "config.toml")
    assert old.family.preset == "suburban" and held_out_digest(old) == held_out_digest(suburban)
    # the same table as a user's file: the keys beside the preset override it
    user = tmp_path / "mine.toml"
    user.write_text(dump_toml(data))
    mine = load_config(user)
    assert mine.family.city_parameters() == (0.3, 500.0, 15.0) and held_out_digest(mine) == held_out_digest(
        city(preset="urban"))


def test_the_shipped_city_familys_archived_runs_read_as_they_ran():
    from pathlib import Path

    root = Path(__file__).parent.parent
    shipped = load_config(root / "configs" / "family_city_n2.toml")
    for path in sorted((root / "results").glob("generalise*/family_city_n2*/config.toml"))[:2]:
        assert load_config(path).family.city_parameters() == shipped.family.city_parameters() == CITY_PRESETS["urban"]


# ---------------------------------------------------------------------- which map a command of one map flew
def test_reference_on_a_family_config_says_which_map_it_used(tmp_path, capsys):
    from uavbs_marl.cli import reference

    path = tmp_path / "fam.toml"
    path.write_text(dump_toml({"scenario": {"name": "f", "width": 6, "height": 6, "flight_time": 12,
                                            "landing": [[0, 0]], "family": {"kind": "uniform", "users": [1, 2],
                                                                            "obstacles": [0, 1], "held_out": 2}},
                               "env": {"observation": "map"}, "train": {"agent": "ippo"}}))
    assert reference.main([str(path), "--no-cache"]) == 0
    out = capsys.readouterr().out
    assert "map f_m0: training map 0 of the uniform family f" in out and "--write-map" in out
    assert reference.main([str(path), "--no-cache", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["map"] == "f_m0"
    one = tmp_path / "one.toml"
    one.write_text(dump_toml({"scenario": {"name": "one", "width": 6, "height": 6, "flight_time": 12,
                                           "users": [[1.0, 1.0]], "obstacles": [], "landing": [[0, 0]]}}))
    assert reference.main([str(one), "--no-cache"]) == 0
    assert "training map" not in capsys.readouterr().out


def test_train_on_a_family_config_says_which_map_its_reference_and_figures_are_of(tmp_path, capsys):
    from uavbs_marl import experiment

    family = {"scenario": {"name": "f", "width": 6, "height": 6, "flight_time": 12, "landing": [[0, 0]],
                           "family": {"kind": "uniform", "users": [1, 2], "obstacles": [0, 1], "held_out": 2,
                                      "train_maps": 4}},
              "env": {"observation": "map"}, "train": {"agent": "ippo", "figures": False},
              "ippo": {"n_envs": 8, "minibatches": 1}}
    cfg = experiment.resolve(family, episodes=8)
    assert experiment.run(cfg, tmp_path / "run", quiet=True) is True
    out = capsys.readouterr().out
    assert ("uniform family f: trains over its first 4 training maps; the reference, figures and summary are of "
            "f_m0, training map 0") in out
