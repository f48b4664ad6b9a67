"""Scenario families (`[scenario.family]`, uavbs_marl.envs.families): deterministic maps per seed, valid maps,
disjoint splits, ITU-R P.1410's city by its formulas, clear refusals of bad parameters, the config's round trip,
and the maps CLI."""

import math

import numpy as np
import pytest
from helpers import ROOT

from uavbs_marl.config import config_from_dict, load_config
from uavbs_marl.envs.families import CITY_PRESETS, HELD_OUT_START
from uavbs_marl.envs.scenario import UNREACHABLE
from uavbs_marl.validation import ConfigError

FAMILIES = ("family_uniform_n1", "family_city_n2", "family_clusters_n3", "family_spread_n1")

# Written down once (2026-12-21, on this repository's CI machine): the digest of the users and obstacles of training
# maps 0..19 and of the 100 held-out maps. Another machine, numpy build or Python must draw the same maps: the held-out
# split is the benchmark's yardstick, and two machines must score policies on the same maps.
DIGESTS = {
    "family_uniform_n1": ("ac228c91297ad79b", "10e8d4dbfbc7a9b7"),
    "family_city_n2": ("119469d978fe2041", "a34b2c49e964f995"),
    "family_clusters_n3": ("e59de60cf124b99a", "cd3da7def7702426"),
    "family_spread_n1": ("588f209aef9ece1e", "ee52c4d99f6eef52"),  # written down 2026-12-25
}


def family(name):
    cfg = load_config(ROOT / "configs" / f"{name}.toml")
    return cfg.family, cfg.template


@pytest.mark.parametrize("name", FAMILIES)
def test_a_seed_gives_the_same_map_on_every_machine(name):
    fam, template = family(name)
    assert fam.digest(template, range(20)) == DIGESTS[name][0]
    assert fam.digest(template, fam.held_out_seeds()) == DIGESTS[name][1]
    assert fam.draw(template, 5) == fam.draw(template, 5) and fam.draw(template, 5) != fam.draw(template, 6)


@pytest.mark.parametrize("name", FAMILIES)
def test_every_map_is_valid(name):
    """200 training maps and the held-out ones: landing cells free, users on the ground outside every footprint and
    within reach (a UAV flies over the user's cell and still lands in time), counts within the family's ranges."""
    fam, template = family(name)
    T = template.flight_time
    for seed in [*range(200), *fam.held_out_seeds()]:
        sc = fam.draw(template, seed)
        assert fam.users[0] <= sc.n_users <= fam.users[1], seed
        if fam.kind != "city":
            assert fam.obstacles[0] <= len(sc.obstacles) <= fam.obstacles[1], seed
        assert all(sc.free_mask[x, y] for x, y in sc.landing.tolist()), seed
        home = sc.distance_home.min(axis=0)  # the nearest landing cell's flight distance
        for x, y in sc.users.tolist():
            assert not any(x0 < x < x1 and y0 < y < y1 for x0, y0, x1, y1, _ in sc.obstacles.tolist()), (seed, x, y)
            cell = min(int(x), sc.width - 1), min(int(y), sc.height - 1)
            assert home[cell] < UNREACHABLE and 2 * home[cell] <= T, (seed, x, y)
        assert (sc.width, sc.height, sc.flight_time, sc.cell_size) == (template.width, template.height, T,
                                                                        template.cell_size)


def test_the_splits_are_disjoint_and_training_never_draws_a_held_out_map():
    fam, template = family("family_uniform_n1")
    held = fam.held_out_seeds()
    assert len(held) == 100 and min(held) == HELD_OUT_START
    drawn = fam.draw_train_seeds(np.random.default_rng(0), 100_000)
    assert drawn.max() < HELD_OUT_START
    with pytest.raises(ValueError, match="outside the training split"):
        fam.train_seed(HELD_OUT_START)
    few = fam.__class__(**{**fam.__dict__, "train_maps": 10})
    assert set(few.draw_train_seeds(np.random.default_rng(1), 1000).tolist()) == set(range(10))
    with pytest.raises(ValueError, match=r"outside the training split \[0, 10\)"):
        few.train_seed(10)
    # the maps themselves differ: no held-out map is a training map in disguise
    train_maps = {str(fam.draw(template, s).to_dict()["users"]) for s in range(300)}
    assert not train_maps & {str(fam.draw(template, s).to_dict()["users"]) for s in held}
    assert fam.draw(template, HELD_OUT_START + 3).name == "family_uniform_n1_h3"
    assert fam.draw(template, 3).name == "family_uniform_n1_m3"


def test_the_city_is_itu_r_p1410s_lattice():
    """A building's side is 1000 sqrt(alpha / beta) m, the lattice's pitch 1000 / sqrt(beta) m, so the built-up
    fraction is alpha; the heights are Rayleigh with scale gamma (mean gamma sqrt(pi / 2))."""
    text = (ROOT / "configs" / "family_city_n2.toml").read_text()
    cfg = load_config(ROOT / "configs" / "family_city_n2.toml")
    assert cfg.family.city_parameters() == CITY_PRESETS["urban"] == (0.3, 500.0, 15.0)
    assert 'preset = "urban"' in text
    big = config_from_dict({"scenario": {"width": 60, "height": 60, "cell_size": 5.0, "flight_time": 40,
                                         "family": {"kind": "city", "preset": "urban", "users": [1, 1]}}})
    fam, template = big.family, big.template
    side = 1000 * math.sqrt(0.3 / 500) / 5.0  # 4.899 cells
    heights = []
    for seed in range(20):
        sc = fam.draw(template, seed)
        boxes = sc.obstacles
        inner = boxes[(boxes[:, 0] > 0) & (boxes[:, 1] > 0) & (boxes[:, 2] < 60) & (boxes[:, 3] < 60)]
        np.testing.assert_allclose(inner[:, 2] - inner[:, 0], side, atol=1e-5)
        np.testing.assert_allclose(inner[:, 3] - inner[:, 1], side, atol=1e-5)
        area = ((boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])).sum()
        assert area / 60**2 == pytest.approx(0.3, abs=0.03)  # 6.7 lattice pitches a side: the edges cut some
        heights += inner[:, 4].tolist()
    assert len(heights) > 500 and np.mean(heights) == pytest.approx(15.0 * math.sqrt(math.pi / 2), rel=0.06)


BAD = [
    ({"kind": "city", "alpha": 1.2}, "scenario.family.alpha"),
    ({"kind": "city", "alpha": -0.1}, "scenario.family.alpha"),
    ({"kind": "city", "alpha": 1.0}, "scenario.family.alpha"),
    ({"users": [4, 2]}, "scenario.family.users"),
    ({"users": [0, 2]}, "scenario.family.users[0]"),
    ({"users": 3}, "scenario.family.users"),
    ({"obstacles": [2, 1]}, "scenario.family.obstacles"),
    ({"obstacles": [0, 60], "obstacle_side": [2, 3]}, "scenario.family.obstacles"),  # 60 boxes of 4 cells: > half
    ({"obstacle_side": [15, 15]}, "scenario.family.obstacle_side"),
    ({"obstacle_height": [0.0, 10.0]}, "scenario.family.obstacle_height[0]"),
    ({"kind": "forest"}, "scenario.family.kind"),
    ({"preset": "village"}, "scenario.family.preset"),
    ({"kind": "city", "alpha": 0.9, "beta": 500.0}, "scenario.family.alpha"),  # streets narrower than a cell
    ({"cluster_radius": 0.0}, "scenario.family.cluster_radius"),
    ({"held_out": 0}, "scenario.family.held_out"),
    ({"no_such_key": 1}, "scenario.family.no_such_key"),
]


@pytest.mark.parametrize("table, field", BAD)
def test_bad_family_parameters_are_refused_with_the_field_named(table, field):
    data = {"scenario": {"width": 15, "height": 15, "flight_time": 50, "cell_size": 5.0, "family": table}}
    with pytest.raises(ConfigError) as err:
        config_from_dict(data)
    assert err.value.field == field, str(err.value)


def test_what_the_family_draws_is_not_also_given():
    for key, value in (("users", [[1.0, 1.0]]), ("obstacles", []), ("routes", [])):
        with pytest.raises(ConfigError) as err:
            config_from_dict({"scenario": {key: value, "family": {}}})
        assert err.value.field == f"scenario.{key}" and "drawn by [scenario.family]" in str(err.value)


def test_a_family_config_round_trips_and_its_first_map_is_the_scenario(tmp_path):
    cfg = load_config(ROOT / "configs" / "family_clusters_n3.toml")
    cfg.save(tmp_path / "again.toml")
    again = load_config(tmp_path / "again.toml")
    assert again.to_dict() == cfg.to_dict() and again.family == cfg.family
    assert cfg.scenario == cfg.family.draw(cfg.template, 0) and cfg.scenario.n_uavs == 3
    assert "[scenario.family]" in (tmp_path / "again.toml").read_text()


def test_training_a_family_with_a_learner_that_cannot_read_maps_is_refused(tmp_path, capsys):
    from helpers import run_train

    out = tmp_path / "x"
    assert run_train("--config", ROOT / "configs" / "family_uniform_n1.toml", "--agent", "tabular", "--out", out) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: train.agent = 'tabular'") and "ippo" in err and "Traceback" not in err
    assert not out.exists()  # refused before the run directory is made


def test_the_maps_cli_writes_one_map_as_a_plain_config_and_draws_the_family(tmp_path, capsys):
    from uavbs_marl import maps

    path = ROOT / "configs" / "family_city_n2.toml"
    assert maps.main([str(path), "--write-map", "h3", str(tmp_path / "h3.toml"), "--figure", str(tmp_path / "m.png")]) == 0
    out = capsys.readouterr().out
    assert DIGESTS["family_city_n2"][1] in out and (tmp_path / "m.png").stat().st_size > 0
    one = load_config(tmp_path / "h3.toml")
    fam, template = family("family_city_n2")
    assert one.family is None and one.scenario == fam.draw(template, HELD_OUT_START + 3)
    assert maps.main([str(path), "--write-map", "h100", str(tmp_path / "x.toml")]) == 2
    assert "h0 .. h99" in capsys.readouterr().err and not (tmp_path / "x.toml").exists()
    assert maps.main([str(path), "--write-map", "3", str(tmp_path)]) == 2  # a folder: refused, nothing written in it
    assert "is a directory" in capsys.readouterr().err and not list(tmp_path.glob("*.tmp"))
    assert maps.main([str(ROOT / "configs" / "paper_n1.toml")]) == 2
    assert "no [scenario.family]" in capsys.readouterr().err


def test_a_held_out_maps_yardstick_is_its_own_optimum_computed_directly():
    """N = 1: the single-UAV DP on the map; N = 2: the joint DP; the bracket closed on both."""
    from uavbs_marl.references.joint import joint_optimum_2
    from uavbs_marl.references.optimal import optimal_single
    from uavbs_marl.references.per_map import map_reference

    for name, count, exact in (("family_uniform_n1", 5, optimal_single), ("family_city_n2", 2, joint_optimum_2)):
        fam, template = family(name)
        for seed in fam.held_out_seeds()[:count]:
            sc = fam.draw(template, seed)
            ref = map_reference(sc, seed)
            assert ref.lower == pytest.approx(exact(sc).value, rel=1e-12) and ref.upper == pytest.approx(ref.lower)
            assert ref.random < ref.baseline <= ref.upper * (1 + 1e-12) and ref.baseline_landed
            assert ref.normalised(ref.upper) == pytest.approx(1.0) and ref.normalised(ref.random) == 0.0


def test_on_family_spread_n1_position_matters_circling_is_far_from_the_optimum():
    """The family where position matters (issue 40, section 5): 40 m cells, 6 to 12 spread users, buildings up to
    60 m, T = 30. On its 100 held-out maps circling at the best cell scores 0.786 normalised (at most 0.85, the
    issue's bound), where family_uniform_n1's circling reaches 0.991; each map's yardstick is its exact optimum."""
    from uavbs_marl.references.optimal import optimal_single
    from uavbs_marl.references.per_map import map_reference, summary

    fam, template = family("family_spread_n1")
    refs = []
    for seed in fam.held_out_seeds():
        refs.append(map_reference(fam.draw(template, seed), seed))
    assert refs[0].upper == pytest.approx(optimal_single(fam.draw(template, refs[0].seed)).value, rel=1e-12)
    score = summary([r.normalised(r.baseline) for r in refs])
    assert score["mean"] == pytest.approx(0.786, abs=0.0005) and score["p5"] < 0.4, score
    assert all(r.baseline_landed and r.random < r.baseline <= r.upper * (1 + 1e-12) for r in refs)


@pytest.mark.parametrize("name", FAMILIES)
def test_the_circling_baseline_lands_in_time_on_every_held_out_map(name):
    from uavbs_marl.envs.rollout import rollout
    from uavbs_marl.references.baselines import circle_policy

    fam, template = family(name)
    for seed in fam.held_out_seeds():
        sc = fam.draw(template, seed)
        r = rollout(sc, circle_policy(sc), 1, 0, "max_snr", "team", expected=True)
        assert r.landed[0] and r.bumps.sum() == 0 and r.safety.sum() == 0, sc.name


def test_the_maps_cli_scores_the_baseline_on_the_held_out_maps(capsys):
    from uavbs_marl import maps

    assert maps.main([str(ROOT / "configs" / "family_uniform_n1.toml"), "--baseline", "--maps", "3"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line.startswith("circling baseline on 3 held-out maps: normalised mean") and "landed on 3" in line
    assert maps.main([str(ROOT / "configs" / "family_uniform_n1.toml"), "--baseline", "--maps", "101"]) == 2
    assert "--maps" in capsys.readouterr().err


def test_a_one_map_run_is_scored_on_the_held_out_maps_and_a_run_of_another_shape_is_refused(tmp_path, capsys):
    """The paper's (x, y, t) table trained on training map 0 (`--write-map 0`), then flown on held-out maps against
    each map's own optimum; a run of other maps' size is refused with the flag named."""
    from helpers import run_train

    from uavbs_marl import maps

    family_cfg = ROOT / "configs" / "family_uniform_n1.toml"
    assert maps.main([str(family_cfg), "--write-map", "0", str(tmp_path / "m0.toml")]) == 0
    assert run_train("--config", tmp_path / "m0.toml", "--agent", "tabular", "--episodes", 3000,
                     "--out", tmp_path / "run") == 0
    capsys.readouterr()
    assert maps.main([str(family_cfg), "--score", str(tmp_path / "run"), "--maps", "4"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line.startswith("tabular (3,000 episodes): ") and "on its own map (family_uniform_n1_m0); on 4 held-out" in line
    assert maps.main([str(ROOT / "configs" / "family_city_n2.toml"), "--score", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --score") and "15 x 15" in err and "Traceback" not in err
