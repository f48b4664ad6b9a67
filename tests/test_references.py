"""The reference bracket: lower <= the joint optimum <= upper, against brute force, on every shipped config,
deterministic, cached, and its command."""

import json
from pathlib import Path

import numpy as np
import pytest

from uavbs_marl import Scenario
from uavbs_marl.agents.registry import make_learner
from uavbs_marl.config import config_from_dict, load_config
from uavbs_marl.envs.rollout import random_policy, rollout
from uavbs_marl.envs.world import DX, DY, landing_mask
from uavbs_marl.reference import main as reference_main
from uavbs_marl.references import bracket as bracket_module
from uavbs_marl.references.baselines import circle_flights, replay
from uavbs_marl.references.bound import lagrangian_bound
from uavbs_marl.references.bracket import certify
from uavbs_marl.references.joint import best_response, flight_value, joint_optimum_2
from uavbs_marl.references.optimal import stay_mask, step_rates

ROOT = Path(__file__).resolve().parents[1]
NEG = -np.inf


@pytest.fixture(autouse=True)
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("UAVBS_REFERENCE_CACHE", str(tmp_path / "references"))


def brute_force_joint(sc, collisions: bool) -> float:
    """The best team value over every flight set the env allows, by dynamic programming over all tuples of
    cells (N UAVs, C cells: C^N states), each UAV's 4 moves or a stay (a blocked move, or held on its
    landing cell at the last step) taken one UAV at a time; collisions off the landing cells allowed or not."""
    N, T = sc.n_uavs, sc.flight_time
    W, H = sc.width, sc.height
    C = W * H
    free = sc.free_mask.ravel()
    stay = stay_mask(sc.free_mask).ravel()
    rates = step_rates(sc).reshape(T, sc.n_users, C)
    home = landing_mask(sc).ravel()
    landing = [int(x * H + y) for x, y in sc.landing.tolist()]
    succ = np.full((C, 4), -1)
    for c in range(C):
        x, y = divmod(c, H)
        for a in range(4):
            nx, ny = x + DX[a], y + DY[a]
            if free[c] and 0 <= nx < W and 0 <= ny < H and free[nx * H + ny]:
                succ[c, a] = nx * H + ny
    grids = np.meshgrid(*[np.arange(C)] * N, indexing="ij")
    clash = np.zeros((C,) * N, dtype=bool)
    for n in range(N):
        for m in range(n + 1, N):
            clash |= (grids[n] == grids[m]) & ~home[grids[n]]
    V = np.full((C,) * N, NEG)
    V[tuple(landing)] = 0.0
    for t in range(T - 1, -1, -1):
        team = np.max(np.stack([rates[t][:, g] for g in grids]), axis=0).sum(axis=0)  # sum_k max_n e_k
        nxt = team + V
        if not collisions:
            nxt[clash] = NEG
        for n in range(N):  # max over UAV n's choices, the others' next cells fixed
            best = np.full_like(nxt, NEG)
            for a in range(4):
                idx = np.where(succ[:, a] >= 0, succ[:, a], 0)
                cand = np.take(nxt, idx, axis=n)
                shape = [1] * N
                shape[n] = C
                best = np.maximum(best, np.where((succ[:, a] >= 0).reshape(shape), cand, NEG))
            can_stay = (stay | (np.arange(C) == landing[n]) & (t == T - 1)).reshape([C if i == n else 1 for i in range(N)])
            best = np.maximum(best, np.where(can_stay, nxt, NEG))
            nxt = best
        V = nxt
    return float(V[tuple(landing)]) / T


def random_scenario(seed, n_uavs):
    rng = np.random.default_rng(seed)
    side = int(rng.integers(5, 7 if n_uavs == 3 else 9))
    T = int(rng.choice([8, 10] if n_uavs == 3 else [8, 10, 12, 14]))
    return Scenario.random(side, side, n_users=int(rng.integers(2, 5)), n_obstacles=int(rng.integers(0, 2)),
                           n_uavs=n_uavs, flight_time=T, seed=seed)


@pytest.mark.parametrize("n_uavs, seed", [(2, 0), (2, 1), (2, 2), (3, 3), (3, 4), (3, 5)])
def test_the_bracket_holds_against_a_brute_force_joint_dp(n_uavs, seed):
    sc = random_scenario(seed, n_uavs)
    exact_free = brute_force_joint(sc, collisions=False)
    exact_all = brute_force_joint(sc, collisions=True)
    b = certify(sc, cache=False)
    assert b.lower <= exact_free + 1e-12
    assert exact_free <= exact_all + 1e-12
    assert exact_all <= b.upper + 1e-9
    assert flight_value(sc, b.cells) == pytest.approx(b.lower, rel=1e-12)
    if n_uavs == 2:  # the joint DP is exact
        assert b.lower == pytest.approx(exact_free, rel=1e-12)
        assert b.upper == pytest.approx(exact_all, rel=1e-12)
        # and the Lagrangian bound, run on N = 2 too, bounds the same optimum
        bound = lagrangian_bound(sc, b.lower, max_iterations=200)
        assert bound.value >= exact_all - 1e-9


@pytest.mark.parametrize("name", ["paper_n2", "clusters_n2"])
def test_the_lagrangian_bound_is_at_least_the_joint_optimum_for_two_uavs(name):
    sc = load_config(ROOT / "configs" / f"{name}.toml").scenario
    joint = joint_optimum_2(sc, collisions=True)
    bound = lagrangian_bound(sc, joint.value, max_iterations=100)
    assert bound.value >= joint.value - 1e-9


def test_the_bound_and_its_multipliers_are_deterministic():
    sc = load_config(ROOT / "configs" / "paper_n3.toml").scenario
    ibr = best_response(sc)
    runs = [lagrangian_bound(sc, ibr.value, max_iterations=60) for _ in range(2)]
    assert runs[0].value == runs[1].value and runs[0].iterations == runs[1].iterations == 60
    np.testing.assert_array_equal(runs[0].lam, runs[1].lam)
    a, b = certify(sc, cache=False), certify(sc, cache=False)
    assert (a.lower, a.upper, a.iterations) == (b.lower, b.upper, b.iterations)
    np.testing.assert_array_equal(a.cells, b.cells)


SHIPPED = sorted(p.stem for p in (ROOT / "configs").glob("*.toml") if p.stem != "sweep")
# the joint DP of the N = 2 configs with shared links or moving users takes 10 to 30 s each: they are certified
# by the same code as paper_n2 and clusters_n2 (exact; brute force above), and by test_interference/test_mobility
FAST = [n for n in SHIPPED if not n.endswith("_shared") and not n.startswith("street")]


@pytest.fixture(scope="module")
def shipped_brackets(tmp_path_factory):
    """Certified afresh, in a cache of this module's own (set for its tests, restored after them: the worker's
    later tests read the session's cache again)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("UAVBS_REFERENCE_CACHE", str(tmp_path_factory.mktemp("shipped_references")))
        out = {}
        for name in FAST:
            cfg = load_config(ROOT / "configs" / f"{name}.toml")
            out[name] = (cfg, certify(cfg.scenario, cfg.env.association))
        yield out


@pytest.mark.parametrize("name", FAST)
def test_every_flight_the_project_produces_stays_below_the_upper_bound(name, shipped_brackets):
    """IBR, random moves (each episode), the circling baseline and each learner's greedy flights from a short
    run never score above upper; the lower flights are IBR's or better."""
    cfg, b = shipped_brackets[name]
    sc, assoc = cfg.scenario, cfg.env.association
    tol = 1e-9 * b.upper
    assert b.lower <= b.upper + tol
    if sc.n_uavs > 1:
        assert best_response(sc, assoc).value <= b.lower + tol
    rand = rollout(sc, random_policy(0), 200, 0, assoc, "team", expected=True)
    assert rand.mean_sum_rate.max() <= b.upper + tol
    actions, cells = circle_flights(sc)
    if not sc.battery:  # the planned flight is the flown one (a battery's rule may change it: the flown one below)
        assert flight_value(sc, cells.transpose(1, 0, 2), assoc) <= b.upper + tol
    assert rollout(sc, replay(actions), 1, 0, assoc, "team", expected=True).mean_sum_rate[0] <= b.upper + tol
    for kind, episodes in (("tabular", 2000), ("dqn", 20)):
        data = cfg.to_dict()
        if cfg.family is not None:  # its map 0 as a config of one map (the family's learners: tests/test_pool.py)
            data["scenario"], data["env"]["observation"] = sc.to_dict(), "position"
        data[kind]["episodes"] = episodes
        learner = make_learner(kind, config_from_dict(data))
        learner.train(episodes)
        greedy = rollout(sc, learner.policy, 1, 0, assoc, "team", expected=True)
        assert greedy.mean_sum_rate[0] <= b.upper + tol


@pytest.mark.parametrize("name", ["paper_n3", "fleet_n4", "fleet_n8"])
def test_the_fleets_are_certified_to_half_a_percent(name, shipped_brackets):
    _, b = shipped_brackets[name]
    assert b.gap <= 0.005
    assert b.upper_method.startswith("Lagrangian relaxation")


def test_a_bracket_is_cached_by_content_and_a_damaged_entry_is_recomputed(tmp_path, monkeypatch):
    sc = Scenario.paper().with_n_uavs(3)
    first = certify(sc)
    entries = list((tmp_path / "references").glob("*.json"))
    assert len(entries) == 1
    monkeypatch.setattr(bracket_module, "_solve", lambda *a: pytest.fail("recomputed a cached bracket"))
    again = certify(sc)
    assert (again.lower, again.upper) == (first.lower, first.upper)
    np.testing.assert_array_equal(again.cells, first.cells)
    # another scenario is another entry
    monkeypatch.undo()
    monkeypatch.setenv("UAVBS_REFERENCE_CACHE", str(tmp_path / "references"))
    certify(sc.replace(snr_db=sc.snr_db + 1))
    assert len(list((tmp_path / "references").glob("*.json"))) == 2
    entries[0].write_text('{"lower": 1.0, "upp')  # torn
    assert certify(sc).upper == first.upper
    assert json.loads(entries[0].read_text())["upper"] == first.upper


def test_the_command_prints_and_writes_json(capsys):
    assert reference_main([str(ROOT / "configs" / "paper_n1.toml"), "--n-uavs", "3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"lower", "upper", "gap", "lower_method", "upper_method", "seconds"} <= set(out)
    assert out["n_uavs"] == 3 and out["lower"] <= out["upper"] and out["gap"] <= 0.005
    assert reference_main([str(ROOT / "configs" / "paper_n1.toml")]) == 0
    text = capsys.readouterr().out
    assert "lower 1.39998" in text and "(exact)" in text
    assert reference_main([str(ROOT / "configs" / "paper_n1.toml"), "--n-uavs", "0"]) == 2
    assert "--n-uavs" in capsys.readouterr().err
    assert reference_main([str(ROOT / "configs" / "nonexistent.toml")]) == 2
