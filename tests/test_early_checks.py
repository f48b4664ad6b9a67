"""Everything that can be checked before work starts is checked before work starts (issue 42, part 3): the
scenario's geometry vectorised (a route config of 40,960 waypoints and 4,096 obstacles loads without a
per-waypoint Python loop), with the same verdicts and messages as the loop it replaced; a user inside an obstacle
refused as a waypoint inside one is; `reference`, `maps` and `generalise` refusing what would not fit with
`train`'s estimate; the rules across [env]'s fields refused on load; tune and sweep refusing a setting before Ray
or any run starts."""

import json

import numpy as np
import pytest

from uavbs_marl import ConfigError, Scenario
from uavbs_marl.config import config_from_dict, load_config
from uavbs_marl.envs.shadow import ground_segments_cross_boxes, segments_cross_boxes


# ---------------------------------------------------------------------- the compiled crossing test
def slab_verdicts(start, end, footprints):
    """`segments_cross_boxes` (the 3-D slab test the world's line of sight uses) on ground segments, one by one."""
    boxes = np.zeros((len(footprints), 6))
    boxes[:, [0, 1, 3, 4]] = footprints
    boxes[:, 2], boxes[:, 5] = -1.0, 1.0
    return np.array([bool(segments_cross_boxes(np.append(a, 0.0), np.append(b, 0.0), boxes)) if len(boxes) else False
                     for a, b in zip(start, end)])


@pytest.mark.parametrize("seed", range(4))
def test_the_compiled_ground_test_gives_the_slab_tests_verdict_on_every_segment(seed):
    rng = np.random.default_rng(seed)
    # boxes and segments on a coarse lattice (so that many touch a face, an edge or a corner exactly), some points
    fp = rng.integers(0, 8, (30, 2)).astype(float)
    footprints = np.hstack([fp, fp + rng.integers(1, 4, (30, 2))])
    start = rng.integers(0, 12, (400, 2)).astype(float) / rng.choice([1.0, 2.0], (400, 1))
    end = start.copy()
    moved = rng.random(400) < 0.8
    end[moved] = rng.integers(0, 12, (moved.sum(), 2)) / rng.choice([1.0, 2.0, 3.0], (moved.sum(), 1))
    end[::7, 0] = start[::7, 0]  # vertical and horizontal walks, along the faces too
    end[::11, 1] = start[::11, 1]
    got = ground_segments_cross_boxes(start, end, footprints)
    assert got.any() and not got.all()
    assert got.tolist() == slab_verdicts(start, end, footprints).tolist()
    assert not ground_segments_cross_boxes(start, end, np.zeros((0, 4))).any()


def test_a_point_crosses_a_footprint_only_strictly_inside_it():
    fp = np.array([[1.0, 1.0, 3.0, 2.0]])
    points = np.array([[2.0, 1.5], [1.0, 1.5], [3.0, 2.0], [2.0, 2.0], [0.5, 1.5], [2.999, 1.001]])
    assert ground_segments_cross_boxes(points, points, fp).tolist() == [True, False, False, False, False, True]


# ---------------------------------------------------------------------- the geometry check's verdicts
BASE = {"width": 10, "height": 10, "flight_time": 40, "users": [[1.0, 1.0], [8.0, 8.0]],
        "obstacles": [[4.0, 4.0, 6.0, 6.0, 20.0], [0.0, 6.0, 2.0, 8.0, 10.0]], "landing": [[0, 0]],
        "user_speed": 1.0, "route_end": "bounce"}


def refused(**changes):
    with pytest.raises(ConfigError) as err:
        Scenario.from_dict({**BASE, **changes})
    return err.value


def test_a_user_inside_an_obstacle_is_refused_and_one_on_its_edge_is_not():
    err = refused(users=[[1.0, 1.0], [5.0, 5.5]])
    assert err.field == "scenario.users[1]" and err.value == [5.0, 5.5] and "inside an obstacle" in str(err)
    for edge in ([4.0, 5.0], [6.0, 6.0], [5.0, 4.0]):  # on a face or a corner: on the ground beside it
        assert Scenario.from_dict({**BASE, "users": [[1.0, 1.0], edge]}).n_users == 2
    assert refused(users=[[1.0, 7.0], [9.0, 9.0]]).field == "scenario.users[0]"  # the first such user is named


@pytest.mark.parametrize("routes, field, words", [
    ([[[3.0, 1.0], [11.0, 1.0]], [[9.0, 9.0]]], "scenario.routes[0][1]", "must lie on the map"),
    ([[[3.0, 1.0]], [[5.0, 5.0]]], "scenario.routes[1][0]", "must not lie inside an obstacle"),
    ([[[3.0, 1.0]], [[8.0, 3.0], [3.0, 8.0]]], "scenario.routes[1]", "the walk from [8.0, 3.0] to [3.0, 8.0] crosses"),
    # route 0's walk crosses and route 1 has a waypoint inside: the first route is named, as the loop named it
    ([[[8.0, 2.0], [2.0, 9.0]], [[5.0, 5.0]]], "scenario.routes[0]", "crosses an obstacle"),
    # within a route, a bad waypoint is named before an earlier walk across an obstacle
    ([[[7.0, 7.0], [1.0, 7.0]], [[9.0, 9.0]]], "scenario.routes[0][1]", "must not lie inside an obstacle"),
])
def test_a_bad_route_is_named_as_before(routes, field, words):
    err = refused(routes=routes)
    assert err.field == field and words in str(err), str(err)


def test_a_loop_route_walks_home_across_the_obstacle():
    ok = [[[3.0, 1.0], [9.0, 3.0]], [[9.0, 9.0]]]
    assert Scenario.from_dict({**BASE, "routes": ok}).moving
    err = refused(routes=[[[3.0, 1.0], [9.0, 3.0], [9.0, 9.0]], [[9.0, 9.0]]], route_end="loop")
    assert err.field == "scenario.routes[0]" and "the walk from [9.0, 9.0] to [1.0, 1.0] crosses" in str(err)


def test_a_large_route_config_loads_whole(tmp_path):
    """The issue's size, without the loop over every waypoint and obstacle (its timing: benchmarks/, and the commit
    message): 10 users of 4,096 waypoints each on the streets between 4,096 buildings, and one waypoint moved into
    a building refused by name."""
    rng = np.random.default_rng(0)
    g = np.arange(64) * 0.3 + 0.1
    X, Y = np.meshgrid(g, g)
    obstacles = np.stack([X.ravel(), Y.ravel(), X.ravel() + 0.1, Y.ravel() + 0.1, np.full(X.size, 10.0)], 1)
    streets = (np.arange(64) + 1) * 0.3
    users, routes = [], []
    for _ in range(10):
        a, b = rng.integers(0, 64, 2)
        users.append([streets[a], streets[b]])
        route = []
        for i in range(4096):  # along the streets: x and y change in turn
            a, b = (rng.integers(0, 64), b) if i % 2 == 0 else (a, rng.integers(0, 64))
            route.append([float(streets[a]), float(streets[b])])
        routes.append(route)
    table = {"width": 20, "height": 20, "flight_time": 40, "users": users, "obstacles": obstacles.tolist(),
             "routes": routes, "user_speed": 1.0, "route_end": "bounce", "landing": [[19, 19]]}
    sc = Scenario.from_dict(table)
    assert sc.n_users == 10 and len(sc.obstacles) == 4096 and sum(map(len, sc.routes)) == 40960
    routes[6][3000] = [float(g[5] + 0.05), float(g[9] + 0.05)]  # the middle of a building
    with pytest.raises(ConfigError) as err:
        Scenario.from_dict({**table, "routes": routes})
    assert err.value.field == "scenario.routes[6][3000]" and "inside an obstacle" in str(err.value)


# ---------------------------------------------------------------------- the rules across fields, on load
FAMILY = {"scenario": {"name": "fam", "width": 7, "height": 7, "flight_time": 14, "landing": [[0, 0]],
                       "family": {"kind": "uniform", "users": [1, 2], "obstacles": [0, 1], "held_out": 2}},
          "env": {"observation": "map"}, "train": {"agent": "ippo"}}


def with_env(**env):
    data = json.loads(json.dumps(FAMILY))
    data["env"].update(env)
    return data


def test_a_pool_smaller_than_its_refresh_is_refused_on_load():
    with pytest.raises(ConfigError) as err:
        config_from_dict(with_env(map_pool=1))  # map_refresh's default is 16
    assert err.value.field == "env.map_refresh" and "env.map_pool = 1" in str(err.value)
    config_from_dict(with_env(map_pool=1, map_refresh=1))
    config_from_dict(with_env(map_pool=1, map_refresh=0))
    # a pool that holds the whole training split redraws nothing: map_refresh is not used, so not refused
    data = with_env(map_pool=4)
    data["scenario"]["family"]["train_maps"] = 4
    config_from_dict(data)
    config_from_dict({"env": {"map_pool": 1}})  # one map, no pool


def test_train_refuses_the_pool_before_making_its_run_directory(tmp_path, capsys):
    from helpers import run_train

    from uavbs_marl.validation import dump_toml

    path = tmp_path / "fam.toml"
    path.write_text(dump_toml(with_env(map_pool=1)))
    assert run_train("--config", path, "--out", tmp_path / "run") == 2
    err = capsys.readouterr().err
    assert err.startswith("error: env.map_refresh = 16") and "Traceback" not in err
    assert not (tmp_path / "run").exists()


# ---------------------------------------------------------------------- the reference's memory, before it is spent
HUGE = {"name": "huge", "width": 200, "height": 200, "flight_time": 60, "users": [[10.0, 10.0], [150.0, 120.0]],
        "obstacles": [], "landing": [[0, 0], [1, 0]]}


def estimate_text(err: str) -> str:
    """What a refusal says after its subject: the estimate, the largest part, the limit and the advice."""
    assert err.startswith("error: ") and "Traceback" not in err, err
    return err[err.index("needs an estimated"):]


@pytest.fixture
def memory_limit(monkeypatch):
    from uavbs_marl import resources

    monkeypatch.delenv(resources.MEMORY_ENV, raising=False)
    monkeypatch.delenv(resources.TIME_ENV, raising=False)


def test_reference_refuses_what_train_refuses_with_the_same_estimate(tmp_path, capsys, memory_limit):
    from helpers import run_train

    from uavbs_marl.cli import reference
    from uavbs_marl.validation import dump_toml

    path = tmp_path / "huge.toml"
    path.write_text(dump_toml({"scenario": HUGE}))
    assert run_train("--config", path, "--out", tmp_path / "run") == 2
    train_err = capsys.readouterr().err
    assert reference.main([str(path), "--no-cache"]) == 2
    ref_err = capsys.readouterr().err
    assert estimate_text(ref_err) == estimate_text(train_err)
    assert ref_err.startswith("error: scenario = '200 x 200 cells, 2 users, 0 obstacles, 2 UAVs': the reference")
    assert "joint optimum" in ref_err and not (tmp_path / "run").exists()
    assert reference.main([str(path), "--n-uavs", "1", "--json", "--no-cache"]) == 0  # one UAV's DP fits: computed
    assert json.loads(capsys.readouterr().out)["n_uavs"] == 1


def huge_family(tmp_path):
    from uavbs_marl.validation import dump_toml

    table = {k: v for k, v in HUGE.items() if k not in ("users", "obstacles")}
    table["family"] = {"kind": "uniform", "users": [1, 3], "obstacles": [0, 0], "held_out": 2}
    path = tmp_path / "fam.toml"
    path.write_text(dump_toml({"scenario": table, "env": {"observation": "map"}, "train": {"agent": "ippo"}}))
    return path


def test_maps_and_generalise_refuse_each_maps_reference_before_computing_one(tmp_path, capsys, memory_limit):
    from helpers import fake_run

    from uavbs_marl.cli import generalise, maps

    path = huge_family(tmp_path)
    assert maps.main([str(path)]) == 0  # the family's description needs no reference
    capsys.readouterr()
    assert maps.main([str(path), "--baseline"]) == 2
    err = capsys.readouterr().err
    assert "each map's reference needs an estimated" in err and "joint optimum" in err
    run = fake_run(tmp_path / "run")
    (run / "config.toml").write_text(path.read_text())
    assert generalise.main([str(run)]) == 2
    err = capsys.readouterr().err
    assert "each map's reference needs an estimated" in err and "Traceback" not in err
    assert not (run / "generalisation.json").exists()


# ---------------------------------------------------------------------- tune and sweep: before Ray, before a run
def test_tune_refuses_a_space_whose_corner_breaks_a_rule_before_ray_starts(tmp_path, capsys):
    from uavbs_marl.cli import tune
    from uavbs_marl.validation import dump_toml

    config = tmp_path / "fam.toml"
    config.write_text(dump_toml(with_env(map_pool=4, map_refresh=2)))
    space = tmp_path / "space.toml"
    space.write_text("[env.map_pool]\nchoice = [1, 8]\n")  # map_pool = 1 with map_refresh = 2: refused
    out = tmp_path / "out"
    assert tune.main(["--config", str(config), "--agent", "ippo", "--space", str(space), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: space.env.map_pool = 1") and "env.map_refresh = 2" in err, err
    assert not out.exists()
    space.write_text("[env.map_refresh]\nchoice = [0, 2]\n[env.map_pool]\nchoice = [2, 8]\n")
    assert tune.load_space(space, load_config(config).to_dict(), "ippo")  # every corner valid
    space.write_text("[env.map_refresh]\nchoice = [0, 4]\n[env.map_pool]\nchoice = [2, 8]\n")
    with pytest.raises(ConfigError) as err:  # 4 alone and 2 alone are valid; 4 with 2 is not
        tune.load_space(space, load_config(config).to_dict(), "ippo")
    assert err.value.field == "space" and "env.map_refresh = 4, env.map_pool = 2" in str(err.value)


def test_sweep_refuses_a_run_its_trainer_would_refuse_before_making_its_folder(tmp_path, capsys):
    from uavbs_marl.cli import sweep
    from uavbs_marl.validation import dump_toml

    configs = tmp_path / "configs"
    configs.mkdir()
    (configs / "fam.toml").write_text(dump_toml(FAMILY))  # loads: the learner is the run's, and tabular reads no map
    out = tmp_path / "out"
    assert sweep.main(["--configs", "fam", "--learners", "tabular", "--seeds", "1", "--no-paper30",
                       "--config-dir", str(configs), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: run ") and "train.agent = 'tabular'" in err and "reads maps" in err, err
    assert not out.exists()


def test_tunes_space_errors_list_only_what_a_search_may_set(tmp_path):
    from uavbs_marl.cli import tune

    base = config_from_dict({}).to_dict()
    space = tmp_path / "space.toml"
    for text, field in (("[train.nope]\nchoice = [1]\n", "space.train.nope"),
                        ("[scenario.width]\nchoice = [4]\n", "space.scenario.width"),
                        ("[nowhere.x]\nchoice = [1]\n", "space.nowhere")):
        space.write_text(text)
        with pytest.raises(ConfigError) as err:
            tune.load_space(space, base, "dqn")
        msg = str(err.value)
        assert err.value.field == field, msg
        listed = msg.rsplit(": ", 1)[1].split(" (")[0].split(", ")
        assert listed and not {"seed", "agent", "scenario", "ippo", "tabular"} & set(listed), msg


def python_breadth_first(free, cell):
    from collections import deque

    from uavbs_marl.envs.scenario import UNREACHABLE

    w, h = free.shape
    dist = np.full((w, h), UNREACHABLE, dtype=np.int64)
    if not free[cell]:
        return dist
    dist[cell] = 0
    queue = deque([cell])
    while queue:
        x, y = queue.popleft()
        for nx, ny in ((x, y + 1), (x + 1, y), (x, y - 1), (x - 1, y)):
            if 0 <= nx < w and 0 <= ny < h and free[nx, ny] and dist[nx, ny] == UNREACHABLE:
                dist[nx, ny] = dist[x, y] + 1
                queue.append((nx, ny))
    return dist


@pytest.mark.parametrize("seed", range(3))
def test_the_compiled_flight_distances_are_the_breadth_first_searchs(seed):
    from uavbs_marl.envs.scenario import flight_distances

    rng = np.random.default_rng(seed)
    free = rng.random((23, 17)) < 0.7
    for cell in ((0, 0), (22, 16), tuple(rng.integers(0, [23, 17]))):
        assert np.array_equal(flight_distances(free, cell), python_breadth_first(free, tuple(map(int, cell))))
    one = np.ones((1, 5), dtype=bool)
    assert flight_distances(one, (0, 2)).tolist() == [[2, 1, 0, 1, 2]]
