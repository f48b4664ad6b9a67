"""The Q-net learner (agents/dqn.py): shapes, the TD update by hand, determinism, resuming, learning."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch

from uavbs_marl.agents.dqn import DQNConfig, DQNLearner
from uavbs_marl.agents.schedules import epsilon, step_size
from uavbs_marl.envs.rollout import random_policy, rollout
from uavbs_marl.envs.scenario import Scenario
from uavbs_marl.envs.world import World
from uavbs_marl.references.optimal import optimal_single
from uavbs_marl.validation import ConfigError


def tiny(**kw) -> Scenario:
    """6 x 6 cells of 10 m, two users in the far corner: position matters (a random flight earns
    about half of the best one) and an episode is only 16 steps."""
    base = dict(width=6, height=6, cell_size=10.0, flight_time=16, users=np.array([[5.5, 4.5], [3.5, 5.5]]),
                obstacles=np.zeros((0, 5)), landing=np.array([[0, 0]]), name="tiny")
    base.update(kw)
    return Scenario(**base)


def small_cfg(**kw) -> DQNConfig:
    base = dict(episodes=200, n_envs=20, batch_size=32, learning_starts=64, replay_size=500, target_every=25)
    base.update(kw)
    return DQNConfig(**base)


def numpy_q(net, x, g=0):
    """Reference forward pass of network g, in float64 numpy."""
    w = [p.detach().double().numpy()[g] for p in net.weights]
    b = [p.detach().double().numpy()[g, 0] for p in net.biases]
    h = np.maximum(x @ w[0] + b[0], 0)
    h = np.maximum(h @ w[1] + b[1], 0)
    return h @ w[2] + b[2]


def assert_logs_equal(a, b):
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def assert_same_weights(l1, l2):
    for p, q in zip(l1.core.q.parameters(), l2.core.q.parameters()):
        assert torch.equal(p, q)
    for p, q in zip(l1.core.q_target.parameters(), l2.core.q_target.parameters()):
        assert torch.equal(p, q)


# -------------------------------------------------------------------------------------------------
# networks and interface


def test_network_shapes_and_paper_architecture():
    learner = DQNLearner(Scenario.paper(), DQNConfig())
    assert [tuple(p.shape) for p in learner.core.q.weights] == [(1, 3, 100), (1, 100, 100), (1, 100, 4)]
    assert learner.q_values(np.zeros(3)).shape == (4,)
    assert learner.q_values(np.zeros((2, 5, 3))).shape == (2, 5, 4)
    obs = np.random.default_rng(0).random((7, 3)).astype(np.float32)
    np.testing.assert_allclose(learner.q_values(obs), numpy_q(learner.core.q, obs.astype(np.float64)), rtol=1e-5, atol=1e-5)
    world = World(Scenario.paper(), n_envs=3)
    world.reset(seed=0)
    a = learner.policy(world)
    assert a.shape == (3, 1) and a.dtype.kind == "i"
    assert np.array_equal(a[:, 0], learner.q_values(world.observations()[:, 0]).argmax(-1))
    with pytest.raises(ValueError, match="dimension 3"):
        learner.q_values(np.zeros((2, 5)))


def test_independent_and_shared_networks_for_several_uavs():
    sc = tiny().with_n_uavs(2)
    indep = DQNLearner(sc, small_cfg(), observe_others=True)
    assert indep.core.obs_dim == 5 and indep.core.q.weights[0].shape == (2, 5, 100)
    x = np.random.default_rng(1).random((4, 5)).astype(np.float32)
    for g in (0, 1):
        np.testing.assert_allclose(indep.q_values(x, uav=g), numpy_q(indep.core.q, x.astype(np.float64), g), rtol=1e-5, atol=1e-5)
    assert not np.allclose(indep.q_values(x, 0), indep.q_values(x, 1))  # separately initialised
    shared = DQNLearner(sc, small_cfg(share_parameters=True))
    assert shared.core.q.weights[0].shape == (1, 3, 100)
    np.testing.assert_array_equal(shared.q_values(x[:, :3], 0), shared.q_values(x[:, :3], 1))
    world = World(sc, n_envs=4)
    world.reset(seed=0)
    assert indep.policy(world).shape == (4, 2) and shared.policy(world).shape == (4, 2)
    with pytest.raises(ValueError, match="uav"):
        indep.q_values(x, uav=2)


def test_bad_arguments_are_refused():
    with pytest.raises(ConfigError, match="batch_size"):
        DQNLearner(tiny(), small_cfg(batch_size=0))
    with pytest.raises(ValueError, match="device"):
        DQNLearner(tiny(), small_cfg(), device="tpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="CUDA"):
            DQNLearner(tiny(), small_cfg(), device="cuda")
    assert DQNLearner(tiny(), small_cfg(), device="auto").core.device.type == ("cuda" if torch.cuda.is_available() else "cpu")


# -------------------------------------------------------------------------------------------------
# the update rule, by hand


def _batch(n_uavs=1, d=3):
    rng = np.random.default_rng(3)
    obs = torch.tensor(rng.random((4, n_uavs, d)), dtype=torch.float32)
    nxt = torch.tensor(rng.random((4, n_uavs, d)), dtype=torch.float32)
    act = torch.tensor([[0] * n_uavs, [2] * n_uavs, [2] * n_uavs, [3] * n_uavs])
    rew = torch.tensor(rng.random((4, n_uavs)) * 2, dtype=torch.float32)
    done = torch.tensor([0.0, 1.0, 0.0, 0.0])  # the second transition ends its episode
    return obs, act, rew, nxt, done


@pytest.mark.parametrize("double", [False, True])
def test_td_target_is_reward_plus_discounted_max_and_zero_bootstrap_at_terminal(double):
    learner = DQNLearner(tiny(), small_cfg(double_dqn=double, gamma=0.9))
    # a target network different from the online one, so DQN and Double DQN targets differ
    with torch.no_grad():
        for p in learner.core.q_target.parameters():
            p.add_(torch.randn(p.shape, generator=torch.Generator().manual_seed(5)) * 0.3)
    obs, act, rew, nxt, done = _batch()
    y = learner.td_target(rew, nxt, done).numpy()[0]
    x = nxt[:, 0].double().numpy()
    q_next_target = numpy_q(learner.core.q_target, x)
    if double:
        v = q_next_target[np.arange(4), numpy_q(learner.core.q, x).argmax(-1)]
    else:
        v = q_next_target.max(-1)
    expect = rew[:, 0].numpy() + 0.9 * np.array([1, 0, 1, 1]) * v
    np.testing.assert_allclose(y, expect, rtol=1e-5)
    assert y[1] == pytest.approx(float(rew[1, 0]))  # terminal: the reward alone


def test_one_gradient_step_matches_the_hand_computed_loss_gradient_and_adam_step():
    cfg = small_cfg(loss="mse", lr_start=1e-3, target_every=1000)
    learner = DQNLearner(tiny(), cfg)
    obs, act, rew, nxt, done = _batch()
    x = obs[:, 0].double().numpy()
    a = act[:, 0].numpy()
    y = rew[:, 0].double().numpy() + cfg.gamma * (1 - done.double().numpy()) * numpy_q(learner.core.q_target, nxt[:, 0].double().numpy()).max(-1)
    q_a = numpy_q(learner.core.q, x)[np.arange(4), a]
    b_out_before = learner.core.q.biases[2].detach().clone()
    target_before = [p.clone() for p in learner.core.q_target.parameters()]

    loss = learner.gradient_step(obs, act, rew, nxt, done)

    assert loss == pytest.approx(np.mean((q_a - y) ** 2), rel=1e-5)
    # d loss / d output bias of action k = 2/M * sum over the rows that took k of (Q - y)
    grad_b = np.array([2 / 4 * np.sum((q_a - y)[a == k]) for k in range(4)])
    np.testing.assert_allclose(learner.core.q.biases[2].grad.numpy()[0, 0], grad_b, rtol=1e-4, atol=1e-7)
    # Adam's first step moves each parameter by the step size against the sign of its gradient
    step = (learner.core.q.biases[2].detach() - b_out_before).numpy()[0, 0]
    np.testing.assert_allclose(step, -1e-3 * np.sign(grad_b), rtol=1e-3, atol=1e-9)
    assert step[1] == 0 and grad_b[1] == 0  # no row took action 1
    # the target network only changes at the copy
    assert all(torch.equal(p, q) for p, q in zip(learner.core.q_target.parameters(), target_before))


def test_independent_learners_each_learn_from_their_own_reward():
    learner = DQNLearner(tiny().with_n_uavs(2), small_cfg())
    obs, act, rew, nxt, done = _batch(n_uavs=2)
    learner.gradient_step(obs, act, rew, nxt, done)
    grads = [p.grad[0].clone() for p in learner.core.q.parameters()]
    other = DQNLearner(tiny().with_n_uavs(2), small_cfg())
    rew2 = rew.clone()
    rew2[:, 1] += 5.0  # only UAV 1's reward changes
    other.gradient_step(obs, act, rew2, nxt, done)
    assert all(torch.equal(g, p.grad[0]) for g, p in zip(grads, other.core.q.parameters()))
    assert not torch.equal(learner.core.q.biases[2].grad[1], other.core.q.biases[2].grad[1])


def test_target_network_is_copied_every_target_every_steps():
    learner = DQNLearner(tiny(), small_cfg(target_every=3))
    batch = _batch()
    for i in range(1, 7):
        learner.gradient_step(*batch)
        same = all(torch.equal(p, q) for p, q in zip(learner.core.q.parameters(), learner.core.q_target.parameters()))
        assert same == (i % 3 == 0)


# -------------------------------------------------------------------------------------------------
# training loop, logs, determinism, resuming


def test_train_logs_one_value_per_episode_and_follows_the_schedules():
    cfg = small_cfg(episodes=100)
    learner = DQNLearner(tiny(), cfg)
    logs = learner.train(25)  # rounded up to whole batched rollouts of 20
    assert learner.episode == 40
    assert set(logs) == {"mean_sum_rate", "return", "safety", "bumps", "collisions", "epsilon", "step_size", "loss"}
    assert all(v.shape == (40,) for v in logs.values())
    np.testing.assert_allclose(logs["epsilon"], epsilon(np.arange(40), 100, 14.0))
    np.testing.assert_allclose(logs["step_size"], np.repeat([step_size(0, 100, 0.005, 5e-5, 5), step_size(20, 100, 0.005, 5e-5, 5)], 20))
    assert learner.core.optimizer.param_groups[0]["lr"] == logs["step_size"][-1]
    # 20 envs x 16 steps = 320 transitions in the first rollout: learning starts after 64 of them
    assert np.isfinite(logs["loss"]).all() and learner.grad_steps == 2 * 16 - 3
    assert (logs["mean_sum_rate"] > 0).all() and (logs["safety"] >= 0).all()
    # every UAV is home at the end: the safety controller is part of the environment
    assert np.array_equal(learner.core.world.state.pos[:, 0], np.zeros((20, 2), dtype=np.int64))


def test_same_seed_same_run_and_another_seed_another_run():
    runs = [DQNLearner(tiny(), small_cfg(), seed=s) for s in (4, 4, 5)]
    logs = [r.train(60) for r in runs]
    assert_logs_equal(logs[0], logs[1])
    assert_same_weights(runs[0], runs[1])
    assert not np.array_equal(logs[0]["mean_sum_rate"], logs[2]["mean_sum_rate"])


def test_training_in_chunks_and_resuming_from_a_checkpoint_equal_one_run():
    # replay_size 500 < 3 rollouts x 320 transitions, so the ring buffer wraps; targets are copied
    sc = tiny().with_n_uavs(2)
    kw = dict(observe_others=True, reward_sharing="own", seed=7)
    whole = DQNLearner(sc, small_cfg(), **kw)
    logs_whole = whole.train(100)
    part = DQNLearner(sc, small_cfg(), **kw)
    first = part.train(40)
    buf = io.BytesIO()
    torch.save(part.state_dict(), buf)
    second = part.train(60)
    assert_logs_equal({k: np.concatenate([first[k], second[k]]) for k in first}, logs_whole)
    assert_same_weights(part, whole)

    resumed = DQNLearner(sc, small_cfg(), **{**kw, "seed": 99})  # the checkpoint brings its seed's streams
    buf.seek(0)
    resumed.load_state_dict(torch.load(buf))
    assert resumed.episode == 40
    assert_logs_equal(resumed.train(60), second)
    assert_same_weights(resumed, whole)


def test_mismatched_checkpoints_are_refused():
    ckpt = DQNLearner(tiny(), small_cfg()).state_dict()
    with pytest.raises(ValueError, match="cfg"):
        DQNLearner(tiny(), small_cfg(hidden=50)).load_state_dict(ckpt)
    with pytest.raises(ValueError, match="scenario"):
        DQNLearner(tiny(flight_time=18), small_cfg()).load_state_dict(ckpt)
    with pytest.raises(ValueError, match="n_nets|obs_dim|scenario"):
        DQNLearner(tiny().with_n_uavs(2), small_cfg()).load_state_dict(ckpt)
    with pytest.raises(ValueError, match="checkpoint"):
        DQNLearner(tiny(), small_cfg()).load_state_dict({"q": ckpt["q"]})


# -------------------------------------------------------------------------------------------------
# learning


def test_short_training_clearly_beats_random_flight():
    sc = tiny()
    best = optimal_single(sc).value
    rand = rollout(sc, random_policy(0), n_envs=200).mean_sum_rate.mean()
    learner = DQNLearner(sc, DQNConfig(episodes=1000, n_envs=20, batch_size=64, learning_starts=200, target_every=100))
    logs = learner.train(1000)
    greedy = rollout(sc, learner.policy, expected=True)
    assert greedy.landed.all() and greedy.collisions.sum() == 0
    # at least two thirds of the way from random flight to the optimum
    assert greedy.mean_sum_rate[0] > rand + (2 / 3) * (best - rand)
    # and the curve of the sampled training rate rises
    assert logs["mean_sum_rate"][-100:].mean() > logs["mean_sum_rate"][:100].mean() + 0.1


@pytest.mark.parametrize("fused, eps", [(True, 1e-8), (None, 1e-5)], ids=["dqn-fused", "ppo-default"])
def test_our_adam_is_torchs_adam_bit_for_bit_and_resumes_from_its_state(fused, eps):
    """agents/adam.py calls torch's update as torch.optim.Adam does (the DQN's fused kernel, the PPO's default):
    the same parameters after every step, with the step size changed between steps, and a copy loaded from its
    state_dict midway goes on identically."""
    import copy

    from uavbs_marl.agents.adam import Adam

    torch.manual_seed(0)
    first = torch.nn.Sequential(torch.nn.Linear(6, 16), torch.nn.Tanh(), torch.nn.Linear(16, 4))
    nets = [first, copy.deepcopy(first), copy.deepcopy(first)]
    theirs = torch.optim.Adam(nets[0].parameters(), lr=5e-3, eps=eps, **({"fused": True} if fused else {}))
    ours = Adam(nets[1].parameters(), lr=5e-3, eps=eps, fused=fused)
    resumed = None
    x = torch.randn(64, 6)
    for i, lr in enumerate(np.linspace(5e-3, 1e-4, 12)):
        if i == 6:  # a copy from our state: the checkpoint's round trip
            nets[2].load_state_dict(nets[1].state_dict())
            resumed = Adam(nets[2].parameters(), lr=1.0, eps=eps, fused=fused)
            buffer = io.BytesIO()
            torch.save(ours.state_dict(), buffer)
            buffer.seek(0)
            resumed.load_state_dict(torch.load(buffer))
        pairs = [(theirs, nets[0]), (ours, nets[1])] + ([(resumed, nets[2])] if resumed else [])
        for opt, net in pairs:
            opt.param_groups[0]["lr"] = float(lr)
            opt.zero_grad(set_to_none=True)
            net(x).pow(2).mean().backward()
            opt.step()
        for _, net in pairs[1:]:
            assert all(torch.equal(a, b) for a, b in zip(nets[0].parameters(), net.parameters())), i
    assert ours.state_dict()["state"][0]["step"] == theirs.state_dict()["state"][0]["step"] == 12


def test_training_a_network_does_not_import_torchs_compiler():
    """torch.optim.Adam's first step imports TorchDynamo (1.8 s of CPU a process here); ours does not."""
    import subprocess
    import sys

    code = ("import sys\nfrom uavbs_marl import experiment\nfrom uavbs_marl.agents import registry\n"
            "for agent in ('dqn', 'mappo'):\n"
            "    registry.make_learner(agent, experiment.resolve(None, agent=agent, episodes=20)).train(20)\n"
            "print('torch._dynamo' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"
