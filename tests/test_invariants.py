"""Properties that must hold for every scenario and every policy, checked on random ones (hypothesis):
the safety controller always brings every UAV home in time, no UAV leaves the grid or enters an
obstacle, moves are single steps, and a seeded episode replays exactly."""

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from uavbs_marl import ConfigError, Scenario
from uavbs_marl.envs import uavbs_v0

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def scenarios(draw):
    w = draw(st.integers(4, 12))
    h = draw(st.integers(4, 12))
    try:
        sc = Scenario.random(w, h, draw(st.integers(1, 4)), draw(st.integers(0, 4)),
                             seed=draw(st.integers(0, 2**31)), max_obstacle_side=draw(st.integers(1, 4)))
        sc = sc.with_n_uavs(draw(st.integers(1, 4)))
    except ConfigError:  # no connected layout for this draw, or too few free cells
        assume(False)
    return sc


@st.composite
def action_plans(draw, sc):
    """T x N moves: uniformly random, or runs of one move (which push into walls and obstacles
    and far from home, where the safety controller and boundary hits happen)."""
    T, N = sc.flight_time, sc.n_uavs
    kind = draw(st.sampled_from(["random", "runs"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**31)))
    if kind == "random":
        return rng.integers(0, 4, (T, N))
    runs = np.repeat(rng.integers(0, 4, (T, N)), rng.integers(1, 8, T), axis=0)
    return runs[:T] if len(runs) >= T else np.vstack([runs, rng.integers(0, 4, (T - len(runs), N))])


@SETTINGS
@given(data=st.data())
def test_safety_invariant(data):
    sc = data.draw(scenarios())
    plan = data.draw(action_plans(sc))
    assoc = data.draw(st.sampled_from(["max_snr", "all"]))
    env = uavbs_v0.parallel_env(scenario=sc, association=assoc, observe_others=True)
    env.reset(seed=data.draw(st.integers(0, 2**31)))
    T, N = sc.flight_time, sc.n_uavs
    free, dist = sc.free_mask, sc.distance_home
    scale = np.array([sc.width - 1, sc.height - 1])
    prev = sc.landing.copy()
    for t in range(1, T + 1):
        obs, rew, term, trunc, infos = env.step({f"uav_{n}": int(plan[t - 1, n]) for n in range(N)})
        # positions as the observations report them (the world's cells, normalised)
        pos = np.rint(np.stack([obs[f"uav_{n}"][:2] for n in range(N)]) * scale).astype(int)
        np.testing.assert_array_equal(pos, env.world.state.pos[0])
        assert np.all((pos >= 0) & (pos < [sc.width, sc.height])), "left the grid"
        assert free[pos[:, 0], pos[:, 1]].all(), "entered an obstacle"
        assert np.all(np.abs(pos - prev).sum(axis=1) <= 1), "moved more than one cell"
        assert np.all(dist[np.arange(N), pos[:, 0], pos[:, 1]] <= T - t), "too far from home"
        for n in range(N):
            i = infos[f"uav_{n}"]
            stayed = (pos[n] == prev[n]).all()
            assert not i["boundary_hit"] or stayed  # a boundary hit leaves the UAV in place
            assert not (i["boundary_hit"] and i["safety"])  # a replaced move's hit is void
            assert not i["early_landing"] or (stayed and dist[n, pos[n, 0], pos[n, 1]] == 0)
            assert i["landed"] == ((t == T or i["early_landing"]) and dist[n, pos[n, 0], pos[n, 1]] == 0)
        assert all(term.values()) is (t == T)
        prev = pos
    np.testing.assert_array_equal(prev, sc.landing)  # everyone landed at t = T
    assert env.agents == []


def run_episode(sc, seed, plan, **kw):
    env = uavbs_v0.parallel_env(scenario=sc, **kw)
    obs, infos = env.reset(seed=seed)
    steps = [(obs, infos)]
    for acts in plan:
        steps.append(env.step({f"uav_{n}": int(a) for n, a in enumerate(acts)}))
    return steps


@settings(max_examples=15, deadline=None)
@given(sc=scenarios(), seed=st.integers(0, 2**62), share=st.sampled_from(["team", "own", "difference"]))
def test_seeded_episode_replays(sc, seed, share):
    plan = np.random.default_rng(seed % 1000).integers(0, 4, (sc.flight_time, sc.n_uavs))
    a = run_episode(sc, seed, plan, reward_sharing=share)
    b = run_episode(sc, seed, plan, reward_sharing=share)
    for sa, sb in zip(a, b):
        for da, db in zip(sa, sb):  # obs, (rewards, terminations, truncations,) infos
            assert da.keys() == db.keys()
            for agent in da:
                va, vb = da[agent], db[agent]
                if isinstance(va, dict):
                    for k in va:
                        np.testing.assert_array_equal(va[k], vb[k])
                else:
                    np.testing.assert_array_equal(va, vb)
