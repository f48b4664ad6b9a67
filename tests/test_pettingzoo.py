"""The PettingZoo face (uavbs_v0): PettingZoo's own API tests, spaces, errors, episode end, infos,
and rewards against the paper's formula worked by hand."""

import math

import numpy as np
import pytest
from helpers import run_checked
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test, seed_test

from uavbs_marl import ConfigError, Scenario
from uavbs_marl.envs import uavbs_v0
from uavbs_marl.envs.energy import Energy

CONFIGS = [
    dict(n_uavs=1),
    dict(n_uavs=2, association="all", reward_sharing="own"),
    dict(n_uavs=4, observe_others=True, reward_sharing="difference"),
    dict(scenario=Scenario.random(8, 7, 3, 2, seed=3), n_uavs=3, observe_others=True, reward_sharing="own"),
    dict(scenario=Scenario.paper().replace(channel="al_hourani", los_preset="dense_urban", cell_size=5.0), n_uavs=2),
    # the stay action and the energy model (issue 43): Discrete(5), the energy in the infos
    dict(scenario=Scenario.paper().replace(hover=True, energy=Energy(step_s=0.1)), n_uavs=2, reward_sharing="own"),
]


@pytest.mark.parametrize("kw", CONFIGS)
def test_parallel_api(kw):
    run_checked(parallel_api_test, uavbs_v0.parallel_env(**kw), num_cycles=200)


@pytest.mark.parametrize("kw", CONFIGS)
def test_parallel_seed(kw):
    run_checked(parallel_seed_test, lambda: uavbs_v0.parallel_env(**kw))


@pytest.mark.parametrize("kw", CONFIGS)
def test_aec_api_and_seed(kw):
    run_checked(api_test, uavbs_v0.env(**kw), num_cycles=200)
    run_checked(seed_test, lambda: uavbs_v0.env(**kw))


def test_metadata_and_names():
    env = uavbs_v0.parallel_env(n_uavs=3)
    assert env.metadata["name"] == "uavbs_v0"
    assert env.metadata["render_modes"] == ["human", "rgb_array"]
    assert env.metadata["is_parallelizable"] is True
    assert env.metadata["render_fps"] > 0
    assert env.possible_agents == ["uav_0", "uav_1", "uav_2"]
    assert env.agents == []  # before reset
    env.reset(seed=0)
    assert env.agents == env.possible_agents and env.agents is not env.possible_agents


@pytest.mark.parametrize("n, others, dim", [(1, False, 3), (1, True, 3), (3, False, 3), (3, True, 7), (4, True, 9)])
def test_spaces(n, others, dim):
    env = uavbs_v0.parallel_env(n_uavs=n, observe_others=others)
    for a in env.possible_agents:
        sp = env.observation_space(a)
        assert sp is env.observation_space(a) and env.action_space(a) is env.action_space(a)
        assert sp.shape == (dim,) and sp.dtype == np.float32
        assert np.all(sp.low == 0) and np.all(sp.high == 1)
        assert env.action_space(a).n == 4
    assert env.observation_space("uav_0") is not env.observation_space(env.possible_agents[-1]) or n == 1
    assert env.state_space.shape == (2 * n + 1,)
    obs, _ = env.reset(seed=1)
    for _ in range(5):
        obs, *_ = env.step({a: 1 for a in env.agents})
    for a in env.possible_agents:
        assert obs[a].shape == (dim,) and obs[a].dtype == np.float32
        assert env.observation_space(a).contains(obs[a])
    assert env.state_space.contains(env.state())


def test_observation_and_state_values():
    sc = Scenario.random(9, 6, 2, 0, seed=1).with_n_uavs(3)
    env = uavbs_v0.parallel_env(scenario=sc, observe_others=True)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        obs, *_ = env.step({"uav_0": 1, "uav_1": 0, "uav_2": 1})
    pos = env.world.state.pos[0]
    scale = np.array([sc.width - 1, sc.height - 1])
    t = 3 / sc.flight_time
    for i, a in enumerate(env.possible_agents):
        own = pos[i] / scale
        others = np.concatenate([pos[j] / scale for j in range(3) if j != i])
        np.testing.assert_allclose(obs[a], np.concatenate([own, [t], others]), rtol=1e-6)
    np.testing.assert_allclose(env.state(), np.concatenate([(pos / scale).ravel(), [t]]), rtol=1e-6)


def test_episode_end():
    sc = Scenario.paper()
    env = uavbs_v0.parallel_env(n_uavs=2)
    obs, infos = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for t in range(1, sc.flight_time + 1):
        assert env.agents == ["uav_0", "uav_1"]
        obs, rew, term, trunc, infos = env.step({a: int(rng.integers(4)) for a in env.agents})
        assert set(obs) == set(rew) == set(term) == set(trunc) == set(infos) == {"uav_0", "uav_1"}
        assert all(v is (t == sc.flight_time) for v in term.values())
        assert not any(trunc.values())
        assert all(i["t"] == t for i in infos.values())
    assert env.agents == []
    landing = env.scenario.landing
    np.testing.assert_array_equal(env.world.state.pos[0], landing)  # everyone home
    with pytest.raises(RuntimeError, match="ended"):
        env.step({"uav_0": 0, "uav_1": 0})
    with pytest.raises(RuntimeError):
        env.step({})
    env.reset()
    assert env.agents == ["uav_0", "uav_1"]
    env.step({"uav_0": 0, "uav_1": 0})  # a new episode runs


def test_infos_consistent():
    env = uavbs_v0.parallel_env(n_uavs=3, scenario=Scenario.random(6, 6, 3, 1, seed=2))
    obs, infos = env.reset(seed=5)
    keys = {"rates", "served_users", "safety_activations", "boundary_hits", "collisions", "safety",
            "boundary_hit", "collision", "early_landing", "landed", "action_mask", "t"}
    assert all(set(i) == keys for i in infos.values())
    sums = {a: np.zeros(3, dtype=int) for a in env.agents}
    rng = np.random.default_rng(1)
    while env.agents:
        agents = env.agents
        obs, rew, term, trunc, infos = env.step({a: int(rng.integers(4)) for a in agents})
        served_by = np.full(env.scenario.n_users, -1)
        for a in agents:
            i = infos[a]
            assert set(i) == keys
            assert i["action_mask"].dtype == np.int8 and i["action_mask"].shape == (4,)
            assert i["rates"].shape == (env.scenario.n_users,)
            # rates are zero exactly on the users this UAV does not serve (max_snr)
            mine = i["served_users"]
            assert mine.dtype == np.bool_ and mine.shape == (env.scenario.n_users,)
            assert np.all(i["rates"][~mine] == 0) and np.all(i["rates"][mine] > 0)
            assert np.all(served_by[mine] == -1)  # one UAV per user
            served_by[mine] = 0
            sums[a] += [i["safety"], i["boundary_hit"], i["collision"]]
            assert [i["safety_activations"], i["boundary_hits"], i["collisions"]] == sums[a].tolist()
            penalty = i["safety"] + i["boundary_hit"] + i["collision"]  # all penalties 1.0
            team = sum(infos[b]["rates"].sum() for b in agents)
            assert rew[a] == pytest.approx(team - penalty, abs=1e-12)
        assert np.all(served_by == 0)  # every user served
    assert sum(s.sum() for s in sums.values()) > 0  # random flight: some events happened


def test_action_mask_marks_clean_moves():
    """A move the mask allows never hits a boundary or triggers the safety controller."""
    env = uavbs_v0.parallel_env(n_uavs=2, scenario=Scenario.random(7, 5, 2, 2, seed=4))
    rng = np.random.default_rng(2)
    for _ in range(3):
        obs, infos = env.reset(seed=int(rng.integers(1 << 30)))
        while env.agents:
            acts = {a: int(rng.choice(np.flatnonzero(infos[a]["action_mask"]))) for a in env.agents}
            obs, rew, term, trunc, infos = env.step(acts)
            for a in acts:  # (a UAV with no clean move, landed early, gets an all-ones mask)
                if not infos[a]["early_landing"]:
                    assert not infos[a]["boundary_hit"] and not infos[a]["safety"]


def test_n_uavs_and_scenario_path(tmp_path):
    sc = Scenario.random(6, 5, 2, 1, seed=7)
    path = tmp_path / "sc.toml"
    sc.save(path)
    env = uavbs_v0.parallel_env(scenario=str(path), n_uavs=3)
    assert env.scenario.n_uavs == 3
    np.testing.assert_array_equal(env.scenario.landing, sc.with_n_uavs(3).landing)
    assert uavbs_v0.parallel_env(scenario=path).scenario == sc
    assert uavbs_v0.parallel_env().scenario == Scenario.paper()


@pytest.mark.parametrize("kw, field", [
    (dict(n_uavs=0), "n_uavs"),
    (dict(n_uavs="2"), "n_uavs"),
    (dict(n_uavs=2.0), "n_uavs"),
    (dict(association="best"), "association"),
    (dict(reward_sharing="shared"), "reward_sharing"),
    (dict(observe_others="yes"), "observe_others"),
    (dict(observe_others=1), "observe_others"),
    (dict(render_mode="ansi"), "render_mode"),
    (dict(render_mode="RGB_ARRAY"), "render_mode"),
    (dict(scenario=42), "scenario"),
    (dict(scenario="/nonexistent/scenario.toml"), "scenario file"),
])
def test_bad_constructor_arguments(kw, field):
    with pytest.raises(ConfigError) as err:
        uavbs_v0.parallel_env(**kw)
    assert err.value.field == field
    with pytest.raises(ConfigError):
        uavbs_v0.env(**kw)


def test_bad_reset_arguments():
    env = uavbs_v0.parallel_env()
    with pytest.raises(ConfigError, match="seed"):
        env.reset(seed="0")
    with pytest.raises(ConfigError, match="seed"):
        env.reset(seed=1.5)
    with pytest.raises(ConfigError, match="stream"):
        env.reset(options={"stream": 1})  # a stream without a seed
    with pytest.raises(ConfigError, match="stream"):
        env.reset(seed=0, options={"stream": -1})
    with pytest.raises(ConfigError, match="options"):
        env.reset(seed=0, options=[("stream", 1)])
    with pytest.warns(UserWarning, match="strem"):
        env.reset(seed=0, options={"strem": 1})


@pytest.mark.parametrize("action", [4, -1, 1.5, 1.0, "up", None, True, np.float32(1), np.array([1]), [1]])
def test_bad_actions_refused(action):
    env = uavbs_v0.parallel_env(n_uavs=2)
    env.reset(seed=0)
    before = env.world.state.pos.copy()
    with pytest.raises(ValueError, match="uav_1"):
        env.step({"uav_0": 1, "uav_1": action})
    # nothing moved, the clock did not advance, and the episode goes on normally
    np.testing.assert_array_equal(env.world.state.pos, before)
    assert env.world.t == 0
    _, _, _, _, infos = env.step({"uav_0": 1, "uav_1": 0})
    assert infos["uav_0"]["t"] == 1


@pytest.mark.parametrize("action", [0, 3, np.int64(2), np.int8(1), np.uint8(3), np.array(2)])
def test_integer_actions_accepted(action):
    env = uavbs_v0.parallel_env()
    env.reset(seed=0)
    env.step({"uav_0": action})
    assert env.world.t == 1


def test_bad_agent_names():
    env = uavbs_v0.parallel_env(n_uavs=2)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({"uav_0": 0, "uav_1": 0})  # before reset
    env.reset(seed=0)
    with pytest.raises(KeyError, match="unknown agent"):
        env.step({"uav_0": 0, "uav_1": 0, "uav_2": 0})
    with pytest.raises(KeyError, match="unknown agent"):
        env.step({"uav_0": 0, "uav_7": 0})  # right count, wrong name
    with pytest.raises(KeyError, match="no action for live agent"):
        env.step({"uav_0": 0})
    with pytest.raises(ValueError, match="dict"):
        env.step([0, 0])
    assert env.world.t == 0


def test_aec_bad_action():
    env = uavbs_v0.env(n_uavs=2)
    env.reset(seed=0)
    for bad in (4, "up", 1.5):
        with pytest.raises((AssertionError, ValueError)):
            env.step(bad)


def test_same_seed_same_episode_different_seed_different_fading():
    def episode(seed):
        env = uavbs_v0.parallel_env(n_uavs=2, reward_sharing="own")
        obs, infos = env.reset(seed=seed)
        rng = np.random.default_rng(0)  # the same actions for every seed
        out = []
        while env.agents:
            obs, rew, term, trunc, infos = env.step({a: int(rng.integers(4)) for a in env.agents})
            out.append((obs, rew, infos))
        return out

    a, b, c = episode(11), episode(11), episode(12)
    for (o1, r1, i1), (o2, r2, i2) in zip(a, b):
        assert r1 == r2
        for ag in o1:
            np.testing.assert_array_equal(o1[ag], o2[ag])
            for k in i1[ag]:
                np.testing.assert_array_equal(i1[ag][k], i2[ag][k])
    assert [r for _, r, _ in a] != [r for _, r, _ in c]  # the seed drives the fading


def test_unseeded_reset_continues_the_stream():
    env = uavbs_v0.parallel_env()
    env.reset(seed=3)
    first = [env.step({"uav_0": 0})[1]["uav_0"] for _ in range(5)]
    env.reset()  # no seed: new fading, not a replay
    second = [env.step({"uav_0": 0})[1]["uav_0"] for _ in range(5)]
    assert first != second
    env.reset(seed=3)
    assert [env.step({"uav_0": 0})[1]["uav_0"] for _ in range(5)] == first


def test_returned_arrays_are_not_aliased():
    """Observations and infos from one step are not overwritten by the next."""
    env = uavbs_v0.parallel_env()
    obs0, info0 = env.reset(seed=0)
    obs1, _, _, _, info1 = env.step({"uav_0": 0})
    keep = (obs1["uav_0"].copy(), info1["uav_0"]["rates"].copy(), info1["uav_0"]["action_mask"].copy())
    env.step({"uav_0": 1})
    np.testing.assert_array_equal(obs1["uav_0"], keep[0])
    np.testing.assert_array_equal(info1["uav_0"]["rates"], keep[1])
    np.testing.assert_array_equal(info1["uav_0"]["action_mask"], keep[2])
    assert np.all(obs0["uav_0"] == 0)


# ---------------------------------------------------------------------- rewards by hand
# A 4 x 3 grid without obstacles, two users, two UAVs landing at (0, 0) and (2, 0), altitude 2 m,
# P/N = 10 (10 dB), alpha = 2 and no fading spread (sigma = 0, so X = 0 and R = log2(1 + 10 / d^2)).
# Distinct penalties so that each one shows in the numbers.
HAND = dict(width=4, height=3, altitude=2.0, flight_time=4, users=[[1.0, 2.0], [3.0, 0.0]], obstacles=[],
            landing=[[0, 0], [2, 0]], snr_db=10.0, pathloss_exponent=2.0, rayleigh_scale=0.0, fading=True,
            boundary_penalty=0.5, safety_penalty=0.25, collision_penalty=0.125)
# actions per step, and what the rules make of them (worked out by hand from the module docstring):
# t=1: UAV0 right -> (1,0), UAV1 left -> (1,0): same cell, nobody's landing cell: both collide.
# t=2: UAV0 up -> (1,1); UAV1 down -> off the grid: boundary hit, stays at (1,0).
# t=3: 1 move left after this one. UAV0 up -> (1,2) is 3 from home: safety sends it down, the first
#      move (in action order) along a shortest path: (1,0). UAV1 left -> (0,0) is 2 from (2,0):
#      safety, right -> (2,0).
# t=4: UAV0 left -> (0,0), home. UAV1 on its landing cell with no move left: up would leave, so it
#      is held there (early landing, no penalty).
HAND_ACTIONS = [(1, 3), (0, 2), (0, 3), (3, 0)]
HAND_CELLS = [((1, 0), (1, 0)), ((1, 1), (1, 0)), ((1, 0), (2, 0)), ((0, 0), (2, 0))]
HAND_EVENTS = [  # (collision, boundary, safety, early landing) per UAV
    ((1, 0, 0, 0), (1, 0, 0, 0)),
    ((0, 0, 0, 0), (0, 1, 0, 0)),
    ((0, 0, 1, 0), (0, 0, 1, 0)),
    ((0, 0, 0, 0), (0, 0, 0, 1)),
]


def hand_rate(cell, user):
    d2 = 2.0**2 + (cell[0] + 0.5 - user[0]) ** 2 + (cell[1] + 0.5 - user[1]) ** 2
    return math.log2(1 + 10.0 / d2)


@pytest.mark.parametrize("association", ["max_snr", "all"])
@pytest.mark.parametrize("sharing", ["team", "own", "difference"])
def test_rewards_by_hand(association, sharing):
    sc = Scenario(**HAND)
    env = uavbs_v0.parallel_env(scenario=sc, association=association, reward_sharing=sharing)
    env.reset(seed=0)
    for acts, cells, events in zip(HAND_ACTIONS, HAND_CELLS, HAND_EVENTS):
        _, rew, _, _, infos = env.step({"uav_0": acts[0], "uav_1": acts[1]})
        np.testing.assert_array_equal(env.world.state.pos[0], cells)
        link = np.array([[hand_rate(c, u) for u in HAND["users"]] for c in cells])  # [N, K]
        raw = link.copy()
        # difference: without UAV n the other one serves every user; n adds what it serves over that
        diff = raw.sum(axis=1) if association == "all" else None
        if association == "max_snr":  # the nearer UAV (the larger gain) serves; ties to UAV 0
            d = np.array([[(c[0] + 0.5 - u[0]) ** 2 + (c[1] + 0.5 - u[1]) ** 2 for u in HAND["users"]]
                          for c in cells])
            server = np.where(d[1] < d[0], 1, 0)
            link = link * (np.arange(2)[:, None] == server[None, :])
            diff = [sum(raw[n, k] - raw[1 - n, k] for k in range(len(server)) if server[k] == n) for n in range(2)]
        for n, a in enumerate(("uav_0", "uav_1")):
            coll, bump, safe, landed = events[n]
            assert (infos[a]["collision"], infos[a]["boundary_hit"], infos[a]["safety"], infos[a]["early_landing"]) \
                == tuple(map(bool, events[n]))
            gain = {"team": link.sum(), "own": link[n].sum(), "difference": diff[n]}[sharing]
            expected = gain - 0.125 * coll - 0.5 * bump - 0.25 * safe
            assert rew[a] == pytest.approx(expected, rel=1e-12, abs=1e-12)
            np.testing.assert_allclose(infos[a]["rates"], link[n], rtol=1e-12)
    assert env.agents == []


def test_docstring_sections():
    """The env's docstring keeps the Gymnasium toy-text sections, in order (users read it first)."""
    for cls in (uavbs_v0.raw_env, __import__("uavbs_marl.envs.gym_env", fromlist=["UAVBSEnv"]).UAVBSEnv):
        doc = cls.__doc__
        heads = ["## Description", "## Action Space", "## Observation Space", "## Rewards",
                 "## Starting State", "## Episode End", "## Arguments", "## Info"]
        where = [doc.find(h) for h in heads]
        assert all(w >= 0 for w in where) and where == sorted(where), (cls.__name__, where)


# ---------------------------------------------------------------------- infos, masks in observations, seeds
def assert_infos_match_spec(infos, spec, where):
    for agent, info in infos.items():
        assert set(info) == set(spec), (where, agent)
        for key, (shape, dtype) in spec.items():
            value = np.asarray(info[key])
            assert (value.shape, value.dtype) == (shape, dtype), (where, agent, key, value.shape, value.dtype)


@pytest.mark.parametrize("association", ["max_snr", "all"])
@pytest.mark.parametrize("n_uavs", range(1, 9))
def test_info_values_keep_one_shape_and_dtype(n_uavs, association):
    """Libraries size their buffers from the first infos (TorchRL, Tianshou): every info value has
    the shape and dtype of `info_spec` from reset on, whoever serves whom, over random maps, moves
    and reward modes. The served users are a bool mask that agrees with the rates."""
    rng = np.random.default_rng(1000 * n_uavs + len(association))
    served_counts = set()
    for episode in range(6):
        w, h = (int(v) for v in rng.integers(4, 8, size=2))
        sc = Scenario.random(w, h, int(rng.integers(1, 5)), int(rng.integers(0, 3)), seed=int(rng.integers(1 << 30)),
                             max_obstacle_side=2, flight_time=2 * int(rng.integers(2, 7)))
        env = uavbs_v0.parallel_env(n_uavs=n_uavs, scenario=sc, association=association,
                                    reward_sharing=["team", "own", "difference"][episode % 3])
        spec = uavbs_v0.info_spec(sc.n_users)
        _, infos = env.reset(seed=int(rng.integers(1 << 30)))
        assert_infos_match_spec(infos, spec, "reset")
        while env.agents:
            *_, infos = env.step({a: int(rng.integers(4)) for a in env.agents})
            assert_infos_match_spec(infos, spec, f"t = {env.world.t}")
            served = np.stack([i["served_users"] for i in infos.values()])  # [N, K]
            np.testing.assert_array_equal(served, np.stack([i["rates"] > 0 for i in infos.values()]))
            if association == "all":
                assert served.all()
            else:
                assert (served.sum(axis=0) == 1).all()  # one UAV per user
            served_counts.update(served.sum(axis=1).tolist())
    if n_uavs > 1 and association == "max_snr":
        assert len(served_counts) > 1  # the number served changed: the test could fail on a variable length


@pytest.mark.parametrize("kw", [dict(n_uavs=1), dict(n_uavs=3, observe_others=True)])
def test_action_mask_in_obs(kw):
    """action_mask_in_obs=True: Dict observations {"observation", "action_mask"}, in their space,
    the observation as the default Box's and the mask as in infos; the API tests pass."""
    sc = Scenario.random(6, 5, 2, 1, seed=3)
    plain = uavbs_v0.parallel_env(scenario=sc, **kw)
    masked = uavbs_v0.parallel_env(scenario=sc, action_mask_in_obs=True, **kw)
    for a in masked.possible_agents:
        space = masked.observation_space(a)
        assert set(space.spaces) == {"observation", "action_mask"}
        assert space["observation"] == plain.observation_space(a)
        assert space["action_mask"].shape == (4,) and space["action_mask"].dtype == np.int8
    rng = np.random.default_rng(0)
    po, _ = plain.reset(seed=4)
    mo, mi = masked.reset(seed=4)
    seen_masks = set()
    while masked.agents:
        for a in masked.possible_agents:
            assert masked.observation_space(a).contains(mo[a])
            np.testing.assert_array_equal(mo[a]["observation"], po[a])
            np.testing.assert_array_equal(mo[a]["action_mask"], mi[a]["action_mask"])
            seen_masks.add(tuple(mo[a]["action_mask"]))
        acts = {a: int(rng.integers(4)) for a in masked.agents}
        po, pr, *_ = plain.step(acts)
        mo, mr, _, _, mi = masked.step(acts)
        assert pr == mr
    assert len(seen_masks) > 1
    run_checked(parallel_api_test, uavbs_v0.parallel_env(scenario=sc, action_mask_in_obs=True, **kw), num_cycles=60)
    run_checked(api_test, uavbs_v0.env(scenario=sc, action_mask_in_obs=True, **kw), num_cycles=60)


BAD_SEEDS = [-1, 2**63, 2**64, -(2**63), 1.0, "0", True, np.float64(3.0)]


@pytest.mark.parametrize("seed", BAD_SEEDS)
def test_one_seed_rule_for_both_faces(seed):
    """Seeds are integers 0..2**63-1 (as train.seed) on both faces; a negative or larger one is refused
    with the same ConfigError on each, before anything is seeded (2**64 would have wrapped to 0)."""
    from uavbs_marl.envs.gym_env import UAVBSEnv

    for face in (uavbs_v0.parallel_env(), uavbs_v0.env(), UAVBSEnv()):
        with pytest.raises(ConfigError) as err:
            face.reset(seed=seed)
        assert err.value.field == "seed" and "[0, 9223372036854775807]" in str(err.value), str(err.value)


def test_seed_range_ends_accepted():
    from uavbs_marl.envs.gym_env import UAVBSEnv

    def first_rewards(face, seed):
        if isinstance(face, UAVBSEnv):
            face.reset(seed=seed)
            return [face.step(0)[1] for _ in range(5)]
        face.reset(seed=seed)
        return [face.step({"uav_0": 0})[1]["uav_0"] for _ in range(5)]

    for seed in (0, 2**63 - 1, np.int64(2**63 - 1), np.uint64(7)):
        assert first_rewards(uavbs_v0.parallel_env(), seed) == first_rewards(UAVBSEnv(), seed)
    assert first_rewards(UAVBSEnv(), 0) != first_rewards(UAVBSEnv(), 2**63 - 1)


def test_every_info_key_documented():
    """The Info sections of both faces name every key of info_spec with its dtype."""
    from uavbs_marl.envs.gym_env import UAVBSEnv

    spec = uavbs_v0.info_spec(3)
    for cls in (uavbs_v0.raw_env, UAVBSEnv):
        info_doc = cls.__doc__.split("## Info")[1]
        for key, (_, dtype) in spec.items():
            assert f'"{key}"' in info_doc, (cls.__name__, key)
        for dtype in ("float64", "bool", "int8", "int"):
            assert dtype in info_doc
