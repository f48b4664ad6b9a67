"""VDN and QMIX (agents/value_decomposition.py): monotonic mixing, the TD target by hand, the team
reward, decentralised acting, exact resuming, and learning on paper_n2."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import plan_with_variants

from uavbs_marl.agents import value_decomposition
from uavbs_marl.agents.dqn import DQNConfig, DQNLearner
from uavbs_marl.agents.value_decomposition import QMIXConfig, QMixer, SumMixer, ValueDecompositionLearner, VDNConfig
from uavbs_marl.config import from_table
from uavbs_marl.envs import uavbs_v0
from uavbs_marl.envs.rollout import random_policy, rollout
from uavbs_marl.envs.scenario import Scenario
from uavbs_marl.envs.world import World
from uavbs_marl.references.bracket import certify
from uavbs_marl.validation import ConfigError

ROOT = Path(__file__).resolve().parents[1]


def tiny(n_uavs=2, **kw) -> Scenario:
    """6 x 6 cells, two users in the far corner, 16 steps (as in test_dqn.py), with `n_uavs` UAVs."""
    base = dict(width=6, height=6, cell_size=10.0, flight_time=16, users=np.array([[5.5, 4.5], [3.5, 5.5]]),
                obstacles=np.zeros((0, 5)), landing=np.array([[0, 0]]), name="tiny")
    base.update(kw)
    return Scenario(**base).with_n_uavs(n_uavs)


SMALL = dict(episodes=200, n_envs=20, batch_size=32, learning_starts=64, replay_size=500, target_every=25)


def vdn(**kw) -> VDNConfig:
    return VDNConfig(**{**SMALL, **kw})


def qmix(**kw) -> QMIXConfig:
    return QMIXConfig(**{**SMALL, "mixing_embed": 8, "hypernet_hidden": 16, **kw})


def numpy_q(net, x, g=0):
    """Network g's Q-values for rows x, in float64 numpy."""
    w = [p.detach().double().numpy()[g] for p in net.weights]
    b = [p.detach().double().numpy()[g, 0] for p in net.biases]
    h = np.maximum(x @ w[0] + b[0], 0)
    h = np.maximum(h @ w[1] + b[1], 0)
    return h @ w[2] + b[2]


def perturb(module, seed):
    """Move a (target) module's weights away from the online ones, so their roles can be told apart."""
    with torch.no_grad():
        for p in module.parameters():
            p.add_(torch.randn(p.shape, generator=torch.Generator().manual_seed(seed)) * 0.3)


def batch(n_uavs=2, d=3, state_dim=5):
    rng = np.random.default_rng(3)
    f = lambda *s: torch.tensor(rng.random(s), dtype=torch.float32)  # noqa: E731
    act = torch.tensor(rng.integers(0, 4, size=(4, n_uavs)))
    done = torch.tensor([0.0, 1.0, 0.0, 0.0])  # the second transition ends its episode
    return dict(obs=f(4, n_uavs, d), act=act, rew=f(4) * 5, next_obs=f(4, n_uavs, d), done=done,
                state=f(4, state_dim), next_state=f(4, state_dim))


def assert_logs_equal(a, b):
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def all_params(learner):
    return [*learner.core.q.parameters(), *learner.core.q_target.parameters(),
            *learner.core.mixer.parameters(), *learner.core.mixer_target.parameters()]


# -------------------------------------------------------------------------------------------------
# the mixers


@pytest.mark.parametrize("hyper_hidden", [0, 16])
def test_qmix_mixing_is_monotonic_in_every_uavs_value_and_depends_on_the_state(hyper_hidden):
    gen = torch.Generator().manual_seed(0)
    mixer = QMixer(n_uavs=3, state_dim=7, embed=8, hyper_hidden=hyper_hidden, generator=gen)
    perturb(mixer, 1)  # weights of either sign, not only the initial ones
    q = (torch.randn(500, 3, generator=gen) * 50).requires_grad_(True)  # Q-values of the scale of the returns
    state = torch.rand(500, 7, generator=gen)
    q_tot = mixer(q, state)
    assert q_tot.shape == (500,)
    (grad,) = torch.autograd.grad(q_tot.sum(), q)
    assert (grad >= 0).all()
    assert (grad > 0).any(dim=0).all()  # every UAV's value counts somewhere
    # the mix is a function of the state: the same Qs in other states mix differently
    other = mixer(q.detach(), torch.rand(500, 7, generator=gen))
    assert not torch.allclose(other, q_tot.detach())
    # raising one UAV's value never lowers Q_tot
    lifted = q.detach().clone()
    lifted[:, 1] += 10.0
    assert (mixer(lifted, state) >= q_tot.detach() - 1e-4).all()


def test_qmix_mixer_is_the_papers_formula():
    gen = torch.Generator().manual_seed(2)
    mixer = QMixer(n_uavs=2, state_dim=5, embed=4, hyper_hidden=0, generator=gen)
    perturb(mixer, 3)
    q, s = torch.randn(6, 2, generator=gen), torch.rand(6, 5, generator=gen)

    def lin(layer, x):
        return x @ layer.weight.detach().double().numpy().T + layer.bias.detach().double().numpy()

    sn, qn = s.double().numpy(), q.double().numpy()
    w1 = np.abs(lin(mixer.hyper_w1, sn)).reshape(6, 2, 4)
    hidden = np.einsum("mn,mne->me", qn, w1) + lin(mixer.hyper_b1, sn)
    hidden = np.where(hidden > 0, hidden, np.expm1(hidden))  # elu
    v = lin(mixer.hyper_v[2], np.maximum(lin(mixer.hyper_v[0], sn), 0))[:, 0]
    expect = np.einsum("me,me->m", hidden, np.abs(lin(mixer.hyper_w2, sn))) + v
    np.testing.assert_allclose(mixer(q, s).detach().numpy(), expect, rtol=1e-5, atol=1e-5)


def test_vdn_mixing_is_the_sum():
    q = torch.randn(5, 3, requires_grad=True)
    q_tot = SumMixer()(q, None)
    torch.testing.assert_close(q_tot, q.sum(-1))
    (grad,) = torch.autograd.grad(q_tot.sum(), q)
    assert torch.equal(grad, torch.ones_like(q))


# -------------------------------------------------------------------------------------------------
# the TD target and the update, by hand


@pytest.mark.parametrize("share", [False, True])
@pytest.mark.parametrize("double", [False, True])
def test_vdn_td_target_is_team_reward_plus_discounted_sum_of_each_uavs_max(share, double):
    learner = ValueDecompositionLearner(tiny(), vdn(share_parameters=share, double_dqn=double, gamma=0.9))
    perturb(learner.core.q_target, 5)
    b = batch()
    y = learner.td_target(b["rew"], b["next_obs"], b["done"]).numpy()
    nxt = b["next_obs"].double().numpy()
    v = np.zeros(4)
    for n in range(2):
        g = 0 if share else n
        q_target = numpy_q(learner.core.q_target, nxt[:, n], g)
        a_star = numpy_q(learner.core.q, nxt[:, n], g).argmax(-1) if double else q_target.argmax(-1)
        v += q_target[np.arange(4), a_star]
    expect = b["rew"].double().numpy() + 0.9 * np.array([1, 0, 1, 1]) * v
    np.testing.assert_allclose(y, expect, rtol=1e-5)
    assert y[1] == pytest.approx(float(b["rew"][1]))  # t = T: the team reward alone


def test_qmix_td_target_mixes_the_target_values_in_the_next_state_with_the_target_mixer():
    learner = ValueDecompositionLearner(tiny(), qmix(gamma=0.95))
    perturb(learner.core.q_target, 6)
    perturb(learner.core.mixer_target, 7)
    b = batch()
    y = learner.td_target(b["rew"], b["next_obs"], b["done"], b["next_state"])
    nxt = b["next_obs"].double().numpy()
    v = np.stack([numpy_q(learner.core.q_target, nxt[:, n], n).max(-1) for n in range(2)], axis=1)
    with torch.no_grad():
        mixed = learner.core.mixer_target(torch.tensor(v, dtype=torch.float32), b["next_state"]).numpy()
        online = learner.core.mixer(torch.tensor(v, dtype=torch.float32), b["next_state"]).numpy()
    assert not np.allclose(mixed, online)
    expect = b["rew"].numpy() + 0.95 * np.array([1, 0, 1, 1]) * mixed
    np.testing.assert_allclose(y.numpy(), expect, rtol=1e-5, atol=1e-5)


def test_one_vdn_step_minimises_the_squared_error_of_the_summed_q_of_the_taken_actions():
    learner = ValueDecompositionLearner(tiny(), vdn(loss="mse", target_every=1000))
    b = batch()
    obs, nxt, act = b["obs"].double().numpy(), b["next_obs"].double().numpy(), b["act"].numpy()
    q_tot = sum(numpy_q(learner.core.q, obs[:, n], n)[np.arange(4), act[:, n]] for n in range(2))
    y = b["rew"].double().numpy() + learner.cfg.gamma * (1 - b["done"].double().numpy()) * sum(
        numpy_q(learner.core.q_target, nxt[:, n], n).max(-1) for n in range(2))
    loss = learner.gradient_step(b["obs"], b["act"], b["rew"], b["next_obs"], b["done"])
    assert loss == pytest.approx(np.mean((q_tot - y) ** 2), rel=1e-5)
    # both UAVs' output biases get the team's error: d loss / d b_n[k] = 2/M sum over rows where n took k
    for n in range(2):
        grad = [2 / 4 * np.sum((q_tot - y)[act[:, n] == k]) for k in range(4)]
        np.testing.assert_allclose(learner.core.q.biases[2].grad.numpy()[n, 0], grad, rtol=1e-4, atol=1e-6)


def test_target_networks_and_target_mixer_are_copied_every_target_every_steps():
    learner = ValueDecompositionLearner(tiny(), qmix(target_every=2))
    b = batch()
    for i in range(1, 5):
        learner.gradient_step(**b)
        online = [*learner.core.q.parameters(), *learner.core.mixer.parameters()]
        target = [*learner.core.q_target.parameters(), *learner.core.mixer_target.parameters()]
        same = all(torch.equal(p, q) for p, q in zip(online, target))
        assert same == (i % 2 == 0)


# -------------------------------------------------------------------------------------------------
# training: the team reward, the states, decentralised acting


def test_one_uav_vdn_is_the_dqn_exactly():
    kw = dict(SMALL, target_every=10)
    dqn = DQNLearner(tiny(1), DQNConfig(**kw), seed=3)
    vd = ValueDecompositionLearner(tiny(1), VDNConfig(**kw), seed=3)
    assert_logs_equal(dqn.train(60), vd.train(60))
    assert all(torch.equal(p, q) for p, q in zip(dqn.core.q.parameters(), vd.core.q.parameters()))


@pytest.mark.parametrize("make_cfg", [vdn, qmix])
def test_training_learns_from_the_team_reward_the_sum_rate_less_every_uavs_penalties(make_cfg):
    sc = tiny(2, collision_penalty=1.5, safety_penalty=0.5, boundary_penalty=2.0)
    learner = ValueDecompositionLearner(sc, make_cfg(), seed=1)
    logs = learner.train(40)
    assert set(logs) == {"mean_sum_rate", "return", "safety", "bumps", "collisions", "epsilon", "step_size", "loss"}
    assert all(v.shape == (40,) for v in logs.values()) and learner.episode == 40
    team_return = logs["mean_sum_rate"] * 16 - 0.5 * logs["safety"] - 2.0 * logs["bumps"] - 1.5 * logs["collisions"]
    np.testing.assert_allclose(logs["return"], team_return, rtol=1e-9, atol=1e-9)
    assert (logs["bumps"] + logs["collisions"] > 0).any()  # the penalties were there to count
    assert np.isfinite(logs["loss"][20:]).all()


def test_qmix_memory_holds_the_global_state_before_and_after_each_step():
    learner = ValueDecompositionLearner(tiny(2), qmix(), seed=2)
    learner.train(20)
    m = {k: v[: len(learner.core.memory)] for k, v in learner.core.memory.data.items()}
    for obs, state in ((m["obs"], m["state"]), (m["next_obs"], m["next_state"])):
        np.testing.assert_array_equal(state[:, :4].numpy(), obs[:, :, :2].reshape(-1, 4).numpy())
        np.testing.assert_allclose(state[:, 4].numpy(), obs[:, 0, 2].numpy(), rtol=1e-6)
    # and it is the PettingZoo env's state(): built by the same World.global_state
    env = uavbs_v0.parallel_env(scenario=tiny(2))
    env.reset(seed=0)
    env.step({a: 1 for a in env.agents})
    pos = env.unwrapped.world.state.pos[0] / 5.0
    np.testing.assert_allclose(env.state(), np.r_[pos.ravel(), 1 / 16], rtol=1e-6)


@pytest.mark.parametrize("make_cfg, mixer", [(vdn, SumMixer), (qmix, QMixer)])
def test_the_mixer_says_whether_the_replay_memory_holds_the_global_states(make_cfg, mixer):
    learner = ValueDecompositionLearner(tiny(2), make_cfg(), seed=2)
    assert type(learner.core.mixer) is mixer and mixer.needs_state == (mixer is QMixer)
    assert learner.core.with_state == mixer.needs_state
    fields = {"obs", "act", "rew", "next_obs", "done"} | ({"state", "next_state"} if mixer.needs_state else set())
    assert set(learner.core.memory.data) == fields
    learner.train(20)
    assert len(learner.core.memory) == 20 * 16 and set(learner.core.memory.state_dict()) == fields | {"ptr", "size"}


def test_needs_state_alone_decides_that_the_states_are_stored_and_given_to_the_mix(monkeypatch):
    """VDN's sum declared to need the state: s and s' are stored and reach the mixer, online and target,
    and, the sum ignoring them, the run is the plain VDN's number for number."""
    given = []

    class StatefulSum(SumMixer):
        needs_state = True

        def forward(self, q, state=None):
            given.append(state is not None and tuple(state.shape) == (q.shape[0], 5))
            return super().forward(q, state)

    plain = ValueDecompositionLearner(tiny(2), vdn(), seed=2)
    monkeypatch.setitem(value_decomposition.MIXERS, VDNConfig, ("vdn", StatefulSum))
    stateful = ValueDecompositionLearner(tiny(2), vdn(), seed=2)
    assert not {"state", "next_state"} & set(plain.core.memory.data)
    assert {"state", "next_state"} <= set(stateful.core.memory.data)
    assert_logs_equal(plain.train(40), stateful.train(40))
    assert len(given) == 2 * stateful.grad_steps > 0 and all(given)  # q_tot's and td_target's mix, each step
    assert all(torch.equal(p, q) for p, q in zip(all_params(plain), all_params(stateful)))
    m = stateful.core.memory.data
    np.testing.assert_array_equal(m["next_state"][:320, :4].numpy(), m["next_obs"][:320, :, :2].reshape(-1, 4).numpy())


@pytest.mark.parametrize("share", [False, True])
def test_policy_is_each_uavs_own_greedy_action_on_its_own_observation(share):
    learner = ValueDecompositionLearner(tiny(2), qmix(share_parameters=share), observe_others=True, seed=4)
    learner.train(20)
    world = World(tiny(2), n_envs=5)
    world.reset(seed=0)
    for _ in range(3):
        world.step(np.random.default_rng(0).integers(0, 4, size=(5, 2)))
    obs = world.observations(observe_others=True)
    actions = learner.policy(world)
    assert actions.shape == (5, 2) and actions.dtype.kind == "i"
    for n in range(2):
        np.testing.assert_array_equal(actions[:, n], learner.q_values(obs[:, n], uav=n).argmax(-1))
    assert rollout(tiny(2), learner.policy, n_envs=3).landed.all()


# -------------------------------------------------------------------------------------------------
# resuming, checkpoints, bad input


@pytest.mark.parametrize("make_cfg", [vdn, qmix])
def test_training_in_chunks_and_resuming_from_a_checkpoint_equal_one_run(make_cfg):
    # replay_size 500 < 3 rollouts x 320 transitions, so the ring buffer wraps; targets are copied
    kw = dict(observe_others=True, seed=7)
    whole = ValueDecompositionLearner(tiny(2), make_cfg(), **kw)
    logs_whole = whole.train(100)
    part = ValueDecompositionLearner(tiny(2), make_cfg(), **kw)
    first = part.train(40)
    buf = io.BytesIO()
    torch.save(part.state_dict(), buf)
    resumed = ValueDecompositionLearner(tiny(2), make_cfg(), **{**kw, "seed": 99})  # the checkpoint brings its streams
    buf.seek(0)
    resumed.load_state_dict(torch.load(buf))
    assert resumed.episode == 40
    second = resumed.train(60)
    assert_logs_equal({k: np.concatenate([first[k], second[k]]) for k in first}, logs_whole)
    assert all(torch.equal(p, q) for p, q in zip(all_params(resumed), all_params(whole)))


def test_mismatched_checkpoints_are_refused():
    ckpt = ValueDecompositionLearner(tiny(2), vdn()).state_dict()
    with pytest.raises(ValueError, match="cfg|learner"):
        ValueDecompositionLearner(tiny(2), qmix()).load_state_dict(ckpt)
    with pytest.raises(ValueError, match="scenario"):
        ValueDecompositionLearner(tiny(3), vdn()).load_state_dict(ckpt)
    with pytest.raises(ValueError, match="learner"):
        ValueDecompositionLearner(tiny(2), vdn()).load_state_dict(DQNLearner(tiny(2), DQNConfig(**SMALL)).state_dict())
    with pytest.raises(ValueError, match="checkpoint"):
        ValueDecompositionLearner(tiny(2), vdn()).load_state_dict({"q": ckpt["q"]})


def test_bad_arguments_are_refused_with_the_field_named():
    with pytest.raises(ConfigError, match="reward_sharing"):
        ValueDecompositionLearner(tiny(2), vdn(), reward_sharing="own")
    with pytest.raises(ConfigError, match="qmix.mixing_embed"):
        ValueDecompositionLearner(tiny(2), qmix(mixing_embed=0))
    with pytest.raises(ConfigError, match="qmix.hypernet_hidden"):
        from_table(QMIXConfig, {"hypernet_hidden": -1}, "qmix")
    with pytest.raises(ConfigError, match="vdn.batch_size"):
        ValueDecompositionLearner(tiny(2), vdn(batch_size=0))
    with pytest.raises(ConfigError, match="vdn"):
        from_table(VDNConfig, {"mixing_embed": 8}, "vdn")  # a QMIX field is unknown to VDN
    with pytest.raises(TypeError, match="VDNConfig or a QMIXConfig"):
        ValueDecompositionLearner(tiny(2), DQNConfig())


# -------------------------------------------------------------------------------------------------
# learning


@pytest.mark.parametrize("make_cfg", [VDNConfig, QMIXConfig])
def test_short_run_on_paper_n2_clearly_beats_random_flight(make_cfg):
    sc = Scenario.load(ROOT / "configs" / "paper_n2.toml")
    best = certify(sc).lower
    rand = rollout(sc, random_policy(0), n_envs=500).mean_sum_rate.mean()
    learner = ValueDecompositionLearner(sc, make_cfg(episodes=1000), seed=0)
    logs = learner.train(1000)
    greedy = rollout(sc, learner.policy, expected=True)
    assert greedy.landed.all()
    # at least two thirds of the way from random flight to the reference (seeds 0, 1 reach 0.90-0.94)
    assert greedy.mean_sum_rate[0] > rand + (2 / 3) * (best - rand)
    assert logs["mean_sum_rate"][-100:].mean() > logs["mean_sum_rate"][:100].mean() + 0.1


# ------------------------------------------------------------------------------------------ the CLIs

TINY_CONFIG = """
[scenario]
name = "tiny2"
width = 6
height = 6
cell_size = 10.0
flight_time = 16
users = [[5.5, 4.5], [3.5, 5.5]]
obstacles = []
landing = [[0, 0], [1, 0]]
[train]
figures = false  # the CLIs' figures are test_train_cli.py's; two PNGs cost about a second a run
[vdn]
n_envs = 8
batch_size = 32
learning_starts = 64
replay_size = 500
target_every = 25
[qmix]
n_envs = 8
batch_size = 32
learning_starts = 64
replay_size = 500
target_every = 25
mixing_embed = 8
hypernet_hidden = 16
"""


@pytest.mark.parametrize("kind", ["vdn", "qmix"])
@pytest.mark.slow(seconds=35)
def test_train_resume_evaluate_sweep_and_report_through_the_clis(tmp_path, kind, monkeypatch, capsys):
    """--agent vdn|qmix: a torch checkpoint, --resume bit-identical to the uninterrupted run, evaluate,
    the sweep's --learners and the report."""
    import json
    import os
    import signal

    from uavbs_marl import checkpoint, experiment, report, sweep, train
    from uavbs_marl.config import load_config
    from uavbs_marl.evaluate import main as evaluate_main

    cfg_path = tmp_path / "tiny2.toml"
    cfg_path.write_text(TINY_CONFIG)
    full, part = tmp_path / "full", tmp_path / "part"
    args = ["--config", str(cfg_path), "--agent", kind, "--episodes", "48", "--quiet"]
    assert train.main(args + ["--out", str(full)]) == 0
    assert (full / f"{kind}.pt").exists()
    append = experiment.MetricsFile.append

    def stop_after(self, k, first, m):
        append(self, k, first, m)
        if first == 16:
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(experiment.MetricsFile, "append", stop_after)
    monkeypatch.setitem(train.registry.LEARNERS, kind, __import__("dataclasses").replace(
        train.registry.LEARNERS[kind], chunk=16))
    assert train.main(args + ["--out", str(part)]) == 130
    monkeypatch.undo()
    assert train.main(["--resume", str(part), "--quiet"]) == 0
    assert (part / "metrics.csv").read_bytes() == (full / "metrics.csv").read_bytes()
    config = load_config(full / "config.toml").to_dict()
    (a, _), (b, _) = checkpoint.load(full, kind, config), checkpoint.load(part, kind, config)
    assert all(torch.equal(a["q"][k], b["q"][k]) for k in a["q"]) and a["episode"] == b["episode"] == 48
    assert all(torch.equal(a["mixer"][k], b["mixer"][k]) for k in a["mixer"])
    s_full, s_part = (json.loads((d / "summary.json").read_text())["learners"][kind] for d in (full, part))
    assert s_full["trajectory"] == s_part["trajectory"] and s_full["mean_sum_rate"] == s_part["mean_sum_rate"]

    capsys.readouterr()
    assert evaluate_main([str(full), "--episodes", "10"]) == 0
    assert f"{kind} (48 episodes)" in json.loads((full / "evaluation.json").read_text())["policies"]

    configs, out = tmp_path / "configs", tmp_path / "sweep"
    configs.mkdir()
    (configs / "tiny2.toml").write_text(TINY_CONFIG)
    # two of the plan's variants: the base, and the own reward, which VDN and QMIX do not accept (team reward only)
    plan = plan_with_variants(tmp_path, ("base", "reward_own"))
    assert sweep.main(["--configs", "tiny2", "--learners", kind, "--quick", "--episodes", "16", "--seeds", "1",
                       "--config-dir", str(configs), "--plan", str(plan), "--out", str(out), "--workers", "2"]) == 0
    done = sorted(p.name for p in out.iterdir() if p.name.startswith("tiny2__"))
    assert done == [f"tiny2__{kind}__base__s0"]
    assert report.main([str(out)]) == 0
    assert f"| tiny2 | 2 | {kind} | base |" in capsys.readouterr().out


@pytest.mark.parametrize("kind", ["vdn", "qmix"])
def test_other_reward_modes_are_refused_naming_the_field(tmp_path, kind, capsys):
    from uavbs_marl import train

    cfg_path = tmp_path / "tiny2.toml"
    cfg_path.write_text(TINY_CONFIG + '[env]\nreward_sharing = "own"\n')
    assert train.main(["--config", str(cfg_path), "--agent", kind, "--out", str(tmp_path / "r"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "env.reward_sharing = 'own'" in err and "'team'" in err and "Traceback" not in err
    assert not (tmp_path / "r").exists()
