"""Datasets of flights in Minari's format (uavbs_marl/offline.py, `uavbs dataset`): what is written is what the
env flies, the reference scores make minari's normalised score the certified score, a family's dataset holds only
training maps, and bad input is refused with one line and nothing written."""

import numpy as np
import pytest
from helpers import SMALL, TINY, run_train, small_config

minari = pytest.importorskip("minari", reason="minari is not installed: pip install -e '.[offline]'")

from uavbs_marl import offline  # noqa: E402
from uavbs_marl.cli.dataset import main as dataset_main  # noqa: E402
from uavbs_marl.config import load_config  # noqa: E402
from uavbs_marl.envs import uavbs_v0  # noqa: E402
from uavbs_marl.envs.families import HELD_OUT_START, Family  # noqa: E402
from uavbs_marl.envs.gym_env import UAVBSEnv  # noqa: E402
from uavbs_marl.envs.rollout import masked_random_policy  # noqa: E402
from uavbs_marl.envs.world import flight_actions  # noqa: E402
from uavbs_marl.references.bracket import certify  # noqa: E402

NO_FADING = SMALL.replace('name = "small"', 'name = "small"\nfading = false')
FAMILY = """
[scenario]
name = "fam"
width = 6
height = 6
flight_time = 10
landing = [[0, 0]]
cell_size = 3.0
[scenario.family]
kind = "uniform"
users = [1, 3]
obstacles = [0, 2]
obstacle_side = [1, 2]
held_out = 5
[env]
observation = "map_centred"
[train]
agent = "ippo"
"""


@pytest.fixture(autouse=True)
def own_storage(tmp_path, monkeypatch):
    """Minari's storage and the references' cache in the test's folder, never ~/.minari or ~/.cache."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari_default"))
    monkeypatch.setenv("UAVBS_REFERENCE_CACHE", str(tmp_path / "refs"))


def write(tmp_path, text, policy, episodes, name, **kw):
    cfg_path = tmp_path / f"{name}.toml"
    cfg_path.write_text(text)
    cfg = load_config(cfg_path)
    out = tmp_path / name
    summary = offline.write_dataset(cfg, policy, episodes, out, **kw)
    return cfg, offline.load_dataset(out), summary


def test_round_trip_equals_the_envs_own_rollout(tmp_path):
    """N = 1, fading on: observations, actions, rewards, masks and seeds read back through minari equal a rollout
    of the Gymnasium env flown here with the reference's moves."""
    cfg, ds, summary = write(tmp_path, SMALL, "optimal", 3, "opt", seed=7, reference_episodes=5)
    sc = cfg.scenario
    moves = flight_actions(sc.free_mask, certify(sc).cells[:, 0])
    meta = ds.storage.get_episode_metadata(range(3))
    assert ds.total_episodes == 3 and ds.total_steps == 3 * sc.flight_time
    for i, (ep, m) in enumerate(zip(ds.iterate_episodes(), meta)):
        assert m["seed"] == 7 + i and m["options"]["map_seed"] == -1
        env = UAVBSEnv(scenario=sc)
        obs, info = env.reset(seed=7 + i)
        observations, rewards, masks = [obs], [], [info["action_mask"]]
        for a in moves:
            obs, r, term, trunc, info = env.step(int(a))
            observations.append(obs)
            rewards.append(r)
            masks.append(info["action_mask"])
        assert term and not trunc
        np.testing.assert_array_equal(ep.observations, np.stack(observations))
        np.testing.assert_array_equal(ep.actions, moves)
        np.testing.assert_array_equal(ep.rewards, rewards)
        np.testing.assert_array_equal(ep.infos["action_mask"], np.stack(masks))
        assert ep.terminations[-1] and not ep.terminations[:-1].any() and not ep.truncations.any()
    # the fading differs between episodes (seed + i): the rewards are not one episode copied
    eps = list(ds.iterate_episodes())
    assert not np.array_equal(eps[0].rewards, eps[1].rewards)
    assert summary["ref_max_score"] == pytest.approx(sc.flight_time * certify(sc).upper, rel=1e-12)


def test_joint_view_round_trip_equals_the_pettingzoo_env(tmp_path):
    """N = 2 through the joint view: the UAVs' observations side by side, a MultiDiscrete action, the team's
    reward (the sum of the PettingZoo env's own-sharing rewards: sum rate less every penalty), [N, 4] masks."""
    cfg, ds, _ = write(tmp_path, TINY, "random", 3, "joint", seed=3, reference_episodes=3)
    assert isinstance(ds.action_space, __import__("gymnasium").spaces.MultiDiscrete)
    assert list(ds.action_space.nvec) == [4, 4]
    for i, ep in enumerate(ds.iterate_episodes()):
        env = uavbs_v0.parallel_env(scenario=cfg.scenario, reward_sharing="own")
        obs, infos = env.reset(seed=3 + i)
        agents = list(env.agents)
        np.testing.assert_array_equal(ep.observations[0], np.concatenate([obs[a] for a in agents]))
        np.testing.assert_array_equal(ep.infos["action_mask"][0], np.stack([infos[a]["action_mask"] for a in agents]))
        for t, joint in enumerate(ep.actions):
            obs, rew, term, trunc, infos = env.step({a: int(joint[n]) for n, a in enumerate(agents)})
            np.testing.assert_array_equal(ep.observations[t + 1], np.concatenate([obs[a] for a in agents]))
            assert ep.rewards[t] == pytest.approx(sum(rew.values()), abs=1e-12)
            np.testing.assert_array_equal(ep.infos["action_mask"][t + 1],
                                          np.stack([infos[a]["action_mask"] for a in agents]))
            # the moves are the masked random policy's: each allowed by the mask it was chosen under
            assert ep.infos["action_mask"][t][np.arange(2), joint].all()
        assert all(term.values())


def test_normalised_scores_are_exact_without_fading(tmp_path):
    """Fading off: the optimal dataset scores 1 and the random one 0 to float error (the random dataset's flights
    are the reference's own); the circling baseline lies between (above 0, at most 1)."""
    _, opt, s_opt = write(tmp_path, NO_FADING, "optimal", 4, "opt", reference_episodes=6)
    returns = [ep.rewards.sum() for ep in opt.iterate_episodes()]
    np.testing.assert_allclose(minari.get_normalized_score(opt, np.array(returns)), 1.0, atol=1e-12)
    _, rnd, s_rnd = write(tmp_path, NO_FADING, "random", 6, "rnd", reference_episodes=6)
    returns = np.array([ep.rewards.sum() for ep in rnd.iterate_episodes()])
    assert minari.get_normalized_score(rnd, returns).mean() == pytest.approx(0.0, abs=1e-12)
    assert returns.std() > 0  # random flights, not one flight six times
    _, circ, _ = write(tmp_path, NO_FADING, "circle", 2, "circ", reference_episodes=6)
    c = minari.get_normalized_score(circ, np.array([ep.rewards.sum() for ep in circ.iterate_episodes()]))
    assert 0.0 < c.mean() <= 1.0 + 1e-12  # on this small map circling is optimal
    assert s_opt["ref_min_score"] == s_rnd["ref_min_score"]  # one random reference, whatever the policy
    # the summary's scores: of the returns, and of the sum rates (equal: these flights pay no penalty)
    assert s_opt["normalized_score"] == pytest.approx(1.0, abs=1e-12) == s_opt["certified_score"]
    assert s_rnd["normalized_score"] == pytest.approx(0.0, abs=1e-12) == s_rnd["certified_score"]


def test_normalised_scores_within_monte_carlo_error_with_fading(tmp_path):
    """Fading on: the references are expectations; the datasets' mean scores are 1 and 0 within 4 standard
    errors of their episodes' fading."""
    for policy, target in (("optimal", 1.0), ("random", 0.0)):
        _, ds, _ = write(tmp_path, SMALL, policy, 60, policy, reference_episodes=60)
        score = minari.get_normalized_score(ds, np.array([ep.rewards.sum() for ep in ds.iterate_episodes()]))
        stderr = score.std(ddof=1) / np.sqrt(len(score))
        assert abs(score.mean() - target) < 4 * stderr + 1e-12, (policy, score.mean(), stderr)
        assert stderr > 0


def test_family_datasets_hold_training_maps_only(tmp_path, monkeypatch):
    """Every map drawn while a family's dataset is written is of the training split; each episode records its map
    seed, and its observations are of that map (obstacle channel)."""
    drawn = []
    real_draw = Family.draw

    def spy(self, template, seed):
        drawn.append(int(seed))
        return real_draw(self, template, seed)

    monkeypatch.setattr(Family, "draw", spy)
    text = FAMILY.replace('held_out = 5', 'held_out = 5\ntrain_maps = 3')
    cfg, ds, summary = write(tmp_path, text, "optimal", 5, "fam", reference_episodes=5)
    seeds = [m["options"]["map_seed"] for m in ds.storage.get_episode_metadata(range(5))]
    assert seeds == [0, 1, 2, 0, 1]
    assert drawn and max(drawn) < HELD_OUT_START and set(drawn) <= {0, 1, 2}
    held_out = set(cfg.family.held_out_seeds())
    assert not held_out & set(seeds) and not held_out & set(summary["map_seeds"])
    for ep, s in zip(ds.iterate_episodes(), seeds):
        sc = real_draw(cfg.family, cfg.template, s)
        env = offline.make_env(cfg, sc)
        first, _ = env.reset(seed=0)
        np.testing.assert_array_equal(ep.observations[0], first)  # the observation shows that map
    # the references are per map: ref_max_score is their mean over the episodes
    uppers = [summary["per_map"][str(s)]["ref_max"] for s in seeds]
    assert summary["ref_max_score"] == pytest.approx(np.mean(uppers), rel=1e-12)


def test_a_trained_runs_policy_flies_the_dataset(tmp_path):
    """--policy RUN_DIR: the run's learner's greedy moves, step for step."""
    cfg_path = small_config(tmp_path, "[train]\nfigures = false\n")
    run = tmp_path / "run"
    assert run_train("--config", cfg_path, "--episodes", 64, "--agent", "tabular", "--out", run) == 0
    cfg = load_config(cfg_path)
    out = tmp_path / "trained"
    offline.write_dataset(cfg, str(run), 2, out, reference_episodes=2)
    ds = offline.load_dataset(out)
    from uavbs_marl.experiment import trained_learners

    run_cfg = load_config(run / "config.toml")
    learner = trained_learners(run, run_cfg, run_cfg.to_dict())["tabular"]
    for i, ep in enumerate(ds.iterate_episodes()):
        env = UAVBSEnv(scenario=cfg.scenario)
        env.reset(seed=i)
        for a in ep.actions:
            assert int(learner.policy(env.world)[0, 0]) == a
            env.step(int(a))


def test_masked_random_moves_pay_no_penalty(tmp_path):
    """With one UAV the masked random flight never hits a boundary or meets the safety controller, so its return
    is T x its mean sum rate: what ref_min_score compares against."""
    cfg = load_config(small_config(tmp_path))
    env = UAVBSEnv(scenario=cfg.scenario)
    for i in range(5):
        ep = offline.fly_episode(env, masked_random_policy([0, i]), i)
        assert not ep["infos"]["safety"].any() and not ep["infos"]["boundary_hit"].any()
        np.testing.assert_allclose(ep["rewards"], ep["infos"]["rates"][1:].sum(axis=1), rtol=0, atol=1e-12)


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err, err
    return err


def test_bad_input_is_refused_and_nothing_is_written(tmp_path, capsys):
    cfg = small_config(tmp_path)
    out = tmp_path / "ds"
    assert dataset_main([str(cfg), "--policy", "optimal", "--episodes", "0", "--out", str(out)]) == 2
    assert "--episodes = 0" in one_line_error(capsys) and not out.exists()
    assert dataset_main([str(cfg), "--policy", "best", "--episodes", "2", "--out", str(out)]) == 2
    assert "--policy 'best'" in one_line_error(capsys) and not out.exists()
    # an existing --out: refused, its content untouched
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert dataset_main([str(cfg), "--policy", "optimal", "--episodes", "2", "--out", str(out)]) == 2
    assert "exists" in one_line_error(capsys)
    assert [p.name for p in out.iterdir()] == ["keep.txt"] and (out / "keep.txt").read_text() == "mine"
    # a map with no way home: the landing cell walled in by buildings as tall as the flight
    walled = tmp_path / "walled.toml"
    walled.write_text(SMALL.replace("obstacles = [[2.0, 1.0, 4.0, 3.0, 20.0]]",
                                    "obstacles = [[1.0, 0.0, 2.0, 1.0, 30.0], [0.0, 1.0, 1.0, 2.0, 30.0]]"))
    new = tmp_path / "walled_ds"
    assert dataset_main([str(walled), "--policy", "optimal", "--episodes", "2", "--out", str(new)]) == 2
    assert "free neighbouring cell" in one_line_error(capsys) and not new.exists()
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []  # no partial directory


def test_a_map_without_a_reference_is_refused_before_any_flight(tmp_path, monkeypatch, capsys):
    """Where the expert has no flight home for a map (certify fails), the command says which map and writes
    nothing."""
    import uavbs_marl.offline as off

    def no_way_home(sc, association="max_snr"):
        raise ValueError("no flight of 12 moves leads from (0, 0) back to the landing cell")

    monkeypatch.setattr(off, "certify", no_way_home)
    out = tmp_path / "ds"
    assert dataset_main([str(small_config(tmp_path)), "--policy", "optimal", "--episodes", "2", "--out", str(out)]) == 2
    err = one_line_error(capsys)
    assert "no reference flight" in err and "small" in err and not out.exists()


def test_the_command_prints_the_id_and_scores(tmp_path, capsys):
    out = tmp_path / "ds"
    cmd = [str(small_config(tmp_path)), "--policy", "circle", "--episodes", "2", "--out", str(out),
           "--reference-episodes", "4"]
    assert dataset_main(cmd) == 0
    text = capsys.readouterr().out
    assert "uavbs/small_n1/circle-v0: 2 episodes, 24 steps" in text and "normalized score" in text
    with offline.datasets_root(out):
        assert "uavbs/small_n1/circle-v0" in minari.list_local_datasets()


HOVER = """
[scenario]
name = "hover"
width = 6
height = 6
flight_time = 24
users = [[5.5, 5.5]]
obstacles = []
landing = [[0, 0]]
cell_size = 10.0
fading = false
"""


def test_a_hovering_optimum_pays_the_boundary_penalty_in_its_return(tmp_path):
    """The optimum hovers over the corner user (4 moves into the walls, which the world allows at the boundary
    penalty): its returns fall 4 penalties short of T x its sum rate, so minari's score of the returns is below 1;
    the summary's certified score, of the sum rates, is 1."""
    cfg, ds, summary = write(tmp_path, HOVER, "optimal", 2, "hover", reference_episodes=4)
    penalty = cfg.scenario.boundary_penalty
    for ep in ds.iterate_episodes():
        assert ep.infos["boundary_hit"].sum() == 4
        # the mask forbade each of those moves: the data says the optimum left the masked moves
        assert not ep.infos["action_mask"][np.arange(24), ep.actions][ep.infos["boundary_hit"][1:].ravel()].any()
        sum_rate = ep.infos["rates"][1:].sum()
        assert ep.rewards.sum() == pytest.approx(sum_rate - 4 * penalty, abs=1e-9)
    assert summary["certified_score"] == pytest.approx(1.0, abs=1e-12)
    span = summary["ref_max_score"] - summary["ref_min_score"]
    assert summary["normalized_score"] == pytest.approx(1.0 - 4 * penalty / span, abs=1e-9)
