"""THE architectural test: the learners' batched fast path and the PettingZoo env are one world.

A `World` of B > 1 stepped by the compiled `step_batch` and the ParallelEnv (B = 1 behind dicts),
given the same scenario, seed and actions, must produce the same cells, rewards, rates,
association and events, bit for bit. World.seed(s) gives env b of a batch stream b of seed s, so
the env reset with (seed=s, options={"stream": b}) is compared with member b, and the plain
reset(seed=s) with member 0.
"""

import numpy as np
import pytest
from numba import njit

from uavbs_marl import Scenario
from uavbs_marl.envs import uavbs_v0
from uavbs_marl.envs.energy import Energy
from uavbs_marl.envs.world import World, n_actions, step_batch, step_env

CASES = [
    # (scenario, association, reward_sharing)
    (Scenario.paper(), "max_snr", "team"),
    (Scenario.paper().with_n_uavs(3), "max_snr", "own"),
    (Scenario.random(9, 8, 4, 3, seed=11).with_n_uavs(4), "all", "team"),
    (Scenario.random(7, 10, 3, 2, seed=12).with_n_uavs(2), "all", "own"),
    (Scenario.random(6, 6, 2, 1, seed=13).with_n_uavs(3).replace(fading=False), "max_snr", "own"),
    (Scenario.random(8, 8, 4, 2, seed=14).with_n_uavs(3), "max_snr", "difference"),
    # probabilistic line of sight (issue 43): the LoS draw per link and step, in both paths alike
    (Scenario.random(8, 8, 4, 2, seed=15).with_n_uavs(3).replace(channel="al_hourani", cell_size=10.0),
     "max_snr", "difference"),
    (Scenario.random(7, 7, 3, 1, seed=16).with_n_uavs(2).replace(channel="al_hourani", los_preset="high_rise"),
     "all", "team"),
    # the stay action (scenario.hover), with and without the energy model
    (Scenario.paper().with_n_uavs(2).replace(hover=True, energy=Energy(step_s=0.25)), "max_snr", "team"),
    (Scenario.random(7, 6, 3, 2, seed=15).with_n_uavs(3).replace(hover=True), "max_snr", "difference"),
    # every option of issue 43 at once
    (Scenario.random(7, 7, 3, 1, seed=17).with_n_uavs(2).replace(channel="al_hourani", hover=True,
                                                                 energy=Energy(step_s=0.25)), "max_snr", "own"),
]
B = 6
SEED = 1234


def batched_run(sc, assoc, share, actions):
    """Fly B envs with the compiled batch kernel; record what each step produced."""
    world = World(sc, B, assoc, share)
    world.reset(seed=SEED)
    keys = ("reward", "link_rate", "served", "safety", "bump", "collide", "early_landing", "energy")
    rec = {k: [] for k in ("pos", "obs", *keys)}
    for t in range(sc.flight_time):
        step_batch(np.ascontiguousarray(actions[t]), world.state, world.static, world.out)
        rec["pos"].append(world.state.pos.copy())
        rec["obs"].append(world.observations(observe_others=True))
        for k in keys:
            rec[k].append(getattr(world.out, k).copy())
    return {k: np.stack(v) for k, v in rec.items()}  # [T, B, ...]


def env_run(sc, assoc, share, actions_b, stream):
    env = uavbs_v0.parallel_env(scenario=sc, association=assoc, reward_sharing=share, observe_others=True)
    options = None if stream is None else {"stream": stream}
    env.reset(seed=SEED, options=options)
    rec = []
    for acts in actions_b:
        obs, rew, term, trunc, infos = env.step({a: int(acts[n]) for n, a in enumerate(env.agents)})
        rec.append((env.world.state.pos[0].copy(), obs, rew, infos))
    assert env.agents == []
    return rec


@pytest.mark.parametrize("sc, assoc, share", CASES)
def test_env_equals_batch_member(sc, assoc, share):
    T, N = sc.flight_time, sc.n_uavs
    actions = np.random.default_rng(7).integers(0, n_actions(sc), (T, B, N)).astype(np.int64)
    actions[:, 1] = 1  # member 1 flies right into the wall, member 2 up: boundary hits and safety
    actions[:, 2] = 0
    ref = batched_run(sc, assoc, share, actions)
    agents = [f"uav_{n}" for n in range(N)]
    for b, stream in [(0, None), (0, 0), (1, 1), (2, 2), (B - 1, B - 1)]:
        run = env_run(sc, assoc, share, actions[:, b], stream)
        for t, (pos, obs, rew, infos) in enumerate(run):
            np.testing.assert_array_equal(pos, ref["pos"][t, b])
            for n, a in enumerate(agents):
                np.testing.assert_array_equal(obs[a], ref["obs"][t, b, n])
                assert rew[a] == ref["reward"][t, b, n]  # exact, not approximate
                i = infos[a]
                np.testing.assert_array_equal(i["rates"], ref["link_rate"][t, b, n])
                served = ref["served"][t, b]
                expected_users = np.ones(sc.n_users, bool) if assoc == "all" else served == n
                np.testing.assert_array_equal(i["served_users"], expected_users)
                assert (i["safety"], i["boundary_hit"], i["collision"], i["early_landing"]) == (
                    ref["safety"][t, b, n], ref["bump"][t, b, n], ref["collide"][t, b, n], ref["early_landing"][t, b, n])
                assert i["safety_activations"] == ref["safety"][: t + 1, b, n].sum()
                assert i["boundary_hits"] == ref["bump"][: t + 1, b, n].sum()
                assert i["collisions"] == ref["collide"][: t + 1, b, n].sum()
                if sc.energy is not None:
                    assert i["energy"] == ref["energy"][t, b, n]
                    assert i["energy_used"] == pytest.approx(ref["energy"][: t + 1, b, n].sum(), rel=1e-12)


def test_the_stream_matters():
    """Members of a batch differ in their fading, so the comparison above pins the stream: member 1's
    actions flown on stream 0 give other rewards than member 1 (else the test could not fail)."""
    sc = Scenario.paper()
    actions = np.random.default_rng(0).integers(0, 4, (sc.flight_time, B, 1)).astype(np.int64)
    actions[:, 1] = actions[:, 0]
    ref = batched_run(sc, "max_snr", "team", actions)
    assert not np.array_equal(ref["reward"][:, 0], ref["reward"][:, 1])  # same moves, other fading
    on_0 = [r["uav_0"] for _, _, r, _ in env_run(sc, "max_snr", "team", actions[:, 1], 0)]
    on_1 = [r["uav_0"] for _, _, r, _ in env_run(sc, "max_snr", "team", actions[:, 1], 1)]
    assert on_0 == ref["reward"][:, 0, 0].tolist()
    assert on_1 == ref["reward"][:, 1, 0].tolist()


def test_world_step_equals_step_batch():
    """World.step (validated) and the raw kernel are the same step."""
    sc = Scenario.random(8, 8, 3, 2, seed=3).with_n_uavs(2)
    actions = np.random.default_rng(1).integers(0, 4, (sc.flight_time, B, 2)).astype(np.int64)
    ref = batched_run(sc, "max_snr", "team", actions)
    w = World(sc, B)
    w.reset(seed=SEED)
    for t in range(sc.flight_time):
        out = w.step(actions[t])
        np.testing.assert_array_equal(out.reward, ref["reward"][t])
        np.testing.assert_array_equal(w.state.pos, ref["pos"][t])


@njit(cache=True, _nrt=False)  # as the world's kernels: no allocation, no slicing (views need the runtime)
def fly(actions, buf, state, static, out, rewards):
    """A learner's own compiled loop: every step of every environment through `step_env`. (At module level and
    cached: compiled inside the test, it took a minute of each run.)"""
    for t in range(actions.shape[0]):
        for b in range(actions.shape[1]):
            for n in range(actions.shape[2]):
                buf[b, n] = actions[t, b, n]
            step_env(b, buf, state, static, out)
            for n in range(actions.shape[2]):
                rewards[t, b, n] = out.reward[b, n]


def test_compiled_loop_calling_step_env():
    """A learner's own compiled loop over `step_env` (the other fast path) flies the same episodes."""
    sc, assoc, share = CASES[2]
    actions = np.random.default_rng(5).integers(0, 4, (sc.flight_time, B, sc.n_uavs)).astype(np.int64)
    ref = batched_run(sc, assoc, share, actions)
    w = World(sc, B, assoc, share)
    w.reset(seed=SEED)
    rewards = np.zeros((sc.flight_time, B, sc.n_uavs))
    fly(actions, np.zeros((B, sc.n_uavs), dtype=np.int64), w.state, w.static, w.out, rewards)
    np.testing.assert_array_equal(rewards, ref["reward"])
    np.testing.assert_array_equal(w.state.pos, ref["pos"][-1])
