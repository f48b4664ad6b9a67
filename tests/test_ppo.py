"""IPPO and MAPPO (`agents/ppo.py`): the masks, GAE, the clipped losses on hand-made numbers, exact resume,
learning on paper_n2, and the plumbing (registry, train, evaluate)."""

import dataclasses
import json
import math

import numpy as np
import pytest
import torch
from helpers import stopped_and_resumed

from uavbs_marl import experiment
from uavbs_marl.agents import registry
from uavbs_marl.agents.ppo import (
    GroupMLP,
    MAPPOConfig,
    ReturnNorm,
    clipped_surrogate,
    clipped_value_loss,
    entropy_of,
    gae,
    masked_log_probs,
)
from uavbs_marl.envs.scenario import Scenario
from uavbs_marl.evaluate import main as evaluate_main

TINY = {"scenario": {"name": "tiny", "width": 6, "height": 6, "flight_time": 12, "users": [[1.0, 5.0], [5.0, 2.0]],
                     "obstacles": [[2.0, 1.0, 4.0, 3.0, 20.0]], "landing": [[0, 0], [1, 0]], "cell_size": 3.0},
        "ippo": {"n_envs": 16}, "mappo": {"n_envs": 16}, "train": {"figures": False}}  # no test here reads them


def test_a_masked_move_has_log_probability_minus_infinity_and_nothing_is_nan():
    logits = torch.tensor([[0.3, -1.0, 2.0, 0.5], [1.0, 1.0, 1.0, 1.0], [5.0, 0.0, 0.0, 0.0]], requires_grad=True)
    mask = torch.tensor([[True, False, True, False], [False, False, False, False], [False, True, True, True]])
    logp = masked_log_probs(logits, mask)
    assert torch.isneginf(logp[0, 1]) and torch.isneginf(logp[0, 3]) and torch.isneginf(logp[2, 0])
    assert torch.allclose(logp[0, [0, 2]].exp().sum(), torch.tensor(1.0))
    # p(2) / p(0) = e^(2.0 - 0.3): the allowed moves keep their relative odds
    assert math.isclose(float((logp[0, 2] - logp[0, 0]).detach()), 1.7, rel_tol=1e-6)
    assert torch.allclose(logp[1].exp(), torch.full((4,), 0.25))  # no move allowed: left unmasked
    h = entropy_of(logp)
    assert math.isclose(float(h[1].detach()), math.log(4), rel_tol=1e-6) and not torch.isnan(h).any()
    (h.sum() + logp[:, 2].sum()).backward()
    assert not torch.isnan(logits.grad).any()  # 0 * log 0 must not poison the gradient
    assert float(logits.grad[0, 1]) == 0.0  # a masked move's logit gets no gradient


def test_a_masked_move_is_never_sampled_in_a_rollout():
    cfg = experiment.resolve(TINY, agent="mappo", episodes=64)
    learner = registry.make_learner("mappo", cfg)
    buf, logs = learner._collect(None)
    chosen = buf["mask"].gather(-1, buf["act"].unsqueeze(-1)).squeeze(-1)
    allowed_any = buf["mask"].any(-1)
    assert bool((chosen | ~allowed_any).all())  # every sampled move was allowed (or nothing was)
    assert torch.isfinite(buf["logp"]).all()
    assert logs["bumps"].sum() == 0  # a boundary hit is a masked move


def test_gae_on_a_three_step_episode_by_hand():
    r = torch.tensor([1.0, 2.0, 3.0])
    v = torch.tensor([0.5, 1.0, 1.5])
    # gamma 0.9, lambda 0.8; the episode ends after step 2 (no bootstrap):
    # delta_2 = 3 - 1.5 = 1.5                 A_2 = 1.5
    # delta_1 = 2 + 0.9 * 1.5 - 1.0 = 2.35    A_1 = 2.35 + 0.72 * 1.5 = 3.43
    # delta_0 = 1 + 0.9 * 1.0 - 0.5 = 1.4     A_0 = 1.4 + 0.72 * 3.43 = 3.8696
    assert torch.allclose(gae(r, v, 0.9, 0.8), torch.tensor([3.8696, 3.43, 1.5]))
    # lambda 1: the advantage is the discounted return minus the value
    assert torch.allclose(gae(r, v, 0.9, 1.0), torch.tensor([1 + 0.9 * 2 + 0.81 * 3 - 0.5, 2 + 0.9 * 3 - 1.0, 1.5]))


def test_the_clipped_surrogate_and_value_loss_by_hand():
    logp = torch.log(torch.tensor([0.6, 0.2]))
    old = torch.log(torch.tensor([0.4, 0.4]))  # ratios 1.5 and 0.5
    adv = torch.tensor([2.0, -2.0])
    # min(1.5 * 2, 1.2 * 2) = 2.4 and min(0.5 * -2, 0.8 * -2) = -1.6: loss -(2.4 - 1.6) / 2
    assert math.isclose(float(clipped_surrogate(logp, old, adv, 0.2)), -0.4, rel_tol=1e-6)
    # inside the clip range the surrogate is the plain ratio times the advantage
    assert math.isclose(float(clipped_surrogate(logp, old, adv, 10.0)), -(3.0 - 1.0) / 2, rel_tol=1e-6)
    v, v_old, y = torch.tensor([2.0]), torch.tensor([1.0]), torch.tensor([3.0])
    # clipped prediction 1.2: max((2 - 3)^2, (1.2 - 3)^2) = 3.24, halved
    assert math.isclose(float(clipped_value_loss(v, v_old, y, 0.2)), 1.62, rel_tol=1e-6)
    assert math.isclose(float(clipped_value_loss(v, v_old, y, 0.0)), 0.5, rel_tol=1e-6)


def test_the_return_statistics_are_exact_over_batches():
    norm, x = ReturnNorm(), torch.arange(10.0)
    norm.update(x[:3])
    norm.update(x[3:])
    assert math.isclose(norm.mean, 4.5) and math.isclose(norm.std, math.sqrt(8.25), rel_tol=1e-12)


@pytest.mark.parametrize("kind", ["ippo", "mappo"])
def test_the_critic_reads_the_global_state_only_for_mappo(kind):
    cfg = experiment.resolve(TINY, agent=kind, episodes=16)
    learner = registry.make_learner(kind, cfg)
    n = cfg.scenario.n_uavs
    assert (learner.n_nets, learner.critic_in) == (1, (2 * n + 1 if kind == "mappo" else 3) + n)  # + the one-hot id
    separate = registry.make_learner(kind, experiment.resolve(
        {**TINY, kind: {"n_envs": 16, "share_parameters": False}}, agent=kind, episodes=16))
    assert (separate.n_nets, separate.actor_in, separate.critic_in) == (n, 3, 2 * n + 1 if kind == "mappo" else 3)


def test_a_stopped_mappo_run_resumes_to_the_same_metrics(tmp_path, monkeypatch):
    monkeypatch.setitem(registry.LEARNERS, "mappo", dataclasses.replace(registry.LEARNERS["mappo"], chunk=32))
    cfg = experiment.resolve(TINY, agent="mappo", episodes=96)
    part = stopped_and_resumed(cfg, tmp_path, monkeypatch, stop_at=32)
    assert evaluate_main([str(part), "--episodes", "20"]) == 0


def test_the_relu_network_is_the_mlp_written_out():
    gen = torch.Generator().manual_seed(3)
    net = GroupMLP(2, 3, 5, 4, 1.0, gen, activation="relu")
    x = torch.randn(2, 7, 3, generator=gen)
    w, b = net.weights, net.biases
    for g in range(2):  # each group is its own MLP: relu(relu(x W0 + b0) W1 + b1) W2 + b2
        h = torch.clamp(x[g] @ w[0][g] + b[0][g], min=0)
        h = torch.clamp(h @ w[1][g] + b[1][g], min=0)
        assert torch.allclose(net(x)[g], h @ w[2][g] + b[2][g], atol=1e-6)
    with pytest.raises(ValueError, match="activation"):
        experiment.resolve({**TINY, "mappo": {"activation": "gelu"}}, agent="mappo")


@pytest.mark.parametrize("share", [True, False])
def test_the_critic_heads_give_each_uav_its_own_value_from_one_row_per_environment(share):
    tiny = {**TINY, "mappo": {"n_envs": 16, "critic_heads": True, "share_parameters": share}}
    learner = registry.make_learner("mappo", experiment.resolve(tiny, agent="mappo", episodes=16))
    world, n = learner.world, learner.n_uavs
    world.reset(seed=0)
    _, critic_x, _ = learner._observe(world)
    assert critic_x.shape == (1, 16, learner.state_dim) and learner.critic_in == learner.state_dim
    with torch.no_grad():
        heads = learner.critic(critic_x)[0]  # [B, N]: head n is UAV n's value
        values = learner._per_uav(learner._values(critic_x), 16)
    assert heads.shape == (16, n) and torch.equal(values, heads)
    buf, _ = learner._collect(None)
    assert buf["critic_x"].shape == (TINY["scenario"]["flight_time"], 1, 16, learner.state_dim)
    assert math.isfinite(learner._update(buf, 0.01, None))


def test_a_stopped_run_with_relu_and_critic_heads_resumes_to_the_same_metrics(tmp_path, monkeypatch):
    monkeypatch.setitem(registry.LEARNERS, "mappo", dataclasses.replace(registry.LEARNERS["mappo"], chunk=32))
    tiny = {**TINY, "mappo": {"n_envs": 16, "critic_heads": True, "activation": "relu"}}
    stopped_and_resumed(experiment.resolve(tiny, agent="mappo", episodes=96), tmp_path, monkeypatch, stop_at=32)


def test_a_checkpoint_from_before_a_setting_existed_loads_as_that_settings_default():
    cfg = experiment.resolve(TINY, agent="mappo", episodes=16)
    state = registry.make_learner("mappo", cfg).state_dict()
    del state["signature"]["cfg"]["activation"], state["signature"]["cfg"]["critic_heads"]
    registry.make_learner("mappo", cfg).load_state_dict(state)  # the defaults: what such a run trained with
    state["signature"]["cfg"]["critic_heads"] = True
    with pytest.raises(ValueError, match="cfg differ"):
        registry.make_learner("mappo", cfg).load_state_dict(state)


def test_a_checkpoint_from_before_fast_tanh_and_update_chunk_loads_as_what_it_ran_not_as_todays_default():
    """The two keys came with new defaults: a checkpoint without them ran torch.tanh on whole minibatches."""
    cfg = experiment.resolve(TINY, agent="mappo", episodes=16)
    state = registry.make_learner("mappo", cfg).state_dict()
    del state["signature"]["cfg"]["fast_tanh"], state["signature"]["cfg"]["update_chunk"]
    with pytest.raises(ValueError, match="cfg differ"):
        registry.make_learner("mappo", cfg).load_state_dict(state)
    old = experiment.resolve({**TINY, "mappo": {"n_envs": 16, "fast_tanh": False, "update_chunk": 0}},
                             agent="mappo", episodes=16)
    registry.make_learner("mappo", old).load_state_dict(state)


def test_a_run_checkpointed_before_a_setting_existed_resumes_and_a_changed_setting_is_refused(tmp_path):
    from uavbs_marl import checkpoint
    full = experiment.resolve(TINY, agent="mappo", episodes=16).to_dict()
    old = json.loads(json.dumps(full))
    del old["mappo"]["activation"], old["mappo"]["critic_heads"]  # as written before the two settings existed
    checkpoint.save(tmp_path, "mappo", {"x": torch.zeros(1)}, old, {"episode": 0})
    state, _ = checkpoint.load(tmp_path, "mappo", full)  # the defaults: what such a run trained with
    assert torch.equal(state["x"], torch.zeros(1))
    old["mappo"]["critic_heads"] = True
    checkpoint.save(tmp_path, "mappo", {"x": torch.zeros(1)}, old, {"episode": 0})
    with pytest.raises(checkpoint.CheckpointError, match="critic_heads"):
        checkpoint.load(tmp_path, "mappo", full)


def test_a_run_written_before_fast_tanh_and_update_chunk_evaluates_and_reruns_as_it_ran(tmp_path):
    """A run directory from before the two keys: its config.toml and checkpoint lack them. Loaded, they mean
    what the run did (torch.tanh, whole minibatches), so evaluate accepts its checkpoint; a hand-written
    experiment file without them gets today's defaults."""
    from uavbs_marl import checkpoint
    from uavbs_marl.config import load_config
    run = tmp_path / "old"
    cfg = experiment.resolve({**TINY, "mappo": {"n_envs": 16, "fast_tanh": False, "update_chunk": 0}},
                             agent="mappo", episodes=32)
    assert experiment.run(cfg, run, quiet=True) is True
    text = (run / "config.toml").read_text()
    stripped = "\n".join(line for line in text.splitlines() if not line.startswith(("fast_tanh", "update_chunk")))
    # PPO's two learners have both keys; bc's and dagger's actor (PPO's) has fast_tanh too
    assert text.count("\nupdate_chunk = ") == 2 and text.count("\nfast_tanh = ") == 4 and "fast_tanh" not in stripped
    (run / "config.toml").write_text(stripped + "\n")
    old = json.loads(json.dumps(cfg.to_dict()))
    for kind in ("ippo", "mappo"):
        del old[kind]["fast_tanh"], old[kind]["update_chunk"]
    state, header = checkpoint.load(run, "mappo", cfg.to_dict())
    checkpoint.save(run, "mappo", state, old, {k: v for k, v in header.items() if k not in ("format", "kind", "config")})
    written = load_config(run / "config.toml")
    assert (written.mappo.fast_tanh, written.mappo.update_chunk) == (False, 0)
    assert evaluate_main([str(run), "--episodes", "4"]) == 0
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "config.toml").write_text(stripped + "\n")  # no run beside it: an experiment file
    mine = load_config(tmp_path / "mine" / "config.toml")
    assert (mine.mappo.fast_tanh, mine.mappo.update_chunk) == (True, 8192)


def test_the_sigmoid_tanh_is_tanh_and_so_is_its_gradient():
    from uavbs_marl.agents.ppo import SigmoidTanh
    x = torch.linspace(-12, 12, 20001, requires_grad=True)
    y = SigmoidTanh.apply(x)
    assert (y - torch.tanh(x)).abs().max() < 3e-7 and y.abs().max() <= 1.0
    (g,) = torch.autograd.grad(y.sum(), x)
    assert torch.allclose(g, 1 - torch.tanh(x.detach()) ** 2, atol=1e-6)
    fast = GroupMLP(2, 3, 5, 4, 1.0, torch.Generator().manual_seed(3), fast_tanh=True)
    plain = GroupMLP(2, 3, 5, 4, 1.0, torch.Generator().manual_seed(3))
    inputs = torch.randn(2, 7, 3)
    assert torch.allclose(fast(inputs), plain(inputs), atol=1e-6) and not torch.equal(fast(inputs), plain(inputs))


class FakeLibc:
    """glibc as `ctypes.CDLL` gives it, recording each mallopt(param, value) and answering `answer` (1: set)."""

    def __init__(self, answer: int = 1):
        self.calls = []

        def mallopt(param, value):
            self.calls.append((param, value))
            return answer
        self.mallopt = mallopt  # a function, which takes the `argtypes` the allocator sets as ctypes' does


def test_the_ppo_learners_set_the_allocators_thresholds_once(monkeypatch):
    """What the project controls of glibc's allocator (agents/allocator.py): a PPO learner's construction calls
    mallopt with a trim threshold of 1 GiB and an mmap threshold of 32 MiB, once per process; without mallopt (not
    glibc) nothing is set and nothing fails. How many page faults glibc then takes is its own heuristics' affair
    (and the machine's: a loaded one counted 7,101 where an idle one counts over 40,960), so it is not asserted."""
    from uavbs_marl.agents import allocator

    libc = FakeLibc()
    opened = []
    monkeypatch.setattr(allocator.ctypes, "CDLL", lambda name: opened.append(name) or libc)
    monkeypatch.setattr(allocator, "_kept", False)
    registry.make_learner("ippo", experiment.resolve(TINY, agent="ippo", episodes=16))
    assert libc.calls == [(allocator.M_MMAP_THRESHOLD, 32 << 20), (allocator.M_TRIM_THRESHOLD, 1 << 30)]
    assert (allocator.M_TRIM_THRESHOLD, allocator.M_MMAP_THRESHOLD) == (-1, -3)  # glibc's malloc.h
    assert allocator.keep_freed_memory() is True
    registry.make_learner("mappo", experiment.resolve(TINY, agent="mappo", episodes=16))
    assert len(libc.calls) == 2 and len(opened) == 1  # once per process: the second learner finds them set

    refused = FakeLibc(answer=0)  # mallopt answers 0 for a value it does not take: not reported as kept
    monkeypatch.setattr(allocator.ctypes, "CDLL", lambda name: refused)
    monkeypatch.setattr(allocator, "_kept", False)
    assert allocator.keep_freed_memory() is False and refused.calls

    def no_libc(name):
        raise OSError(f"{name}: cannot open shared object file")
    monkeypatch.setattr(allocator.ctypes, "CDLL", no_libc)
    monkeypatch.setattr(allocator, "_kept", False)
    assert allocator.keep_freed_memory() is False  # macOS, musl: the allocator left as it is
    registry.make_learner("ippo", experiment.resolve(TINY, agent="ippo", episodes=16))  # and the learner still works


@pytest.mark.parametrize("kind,extra", [("mappo", {"share_parameters": False}), ("ippo", {}),
                                        ("mappo", {"critic_heads": True, "share_parameters": True})])
def test_an_update_in_chunks_is_the_update_of_the_whole_minibatch(kind, extra):
    """The gradient summed over chunks of 7 rows (not a divisor of a minibatch) equals the whole minibatch's up to
    float rounding: the same parameters after an update, the same loss."""
    learners = []
    for chunk in (0, 7 * (1 if extra.get("share_parameters", True) else 2)):
        tiny = {**TINY, kind: {"n_envs": 16, "update_chunk": chunk, **extra}}
        learner = registry.make_learner(kind, experiment.resolve(tiny, agent=kind, episodes=16))
        buf, _ = learner._collect(None)
        learners.append((learner, learner._update(buf, 0.05, None)))
    (whole, loss_whole), (chunked, loss_chunked) = learners
    assert math.isclose(loss_whole, loss_chunked, rel_tol=1e-5, abs_tol=1e-6)
    for a, b in zip([*whole.actor.parameters(), *whole.critic.parameters()],
                    [*chunked.actor.parameters(), *chunked.critic.parameters()]):
        assert torch.allclose(a, b, atol=1e-5), (a - b).abs().max()
    assert any(not torch.equal(a, b) for a, b in zip(whole.actor.parameters(), chunked.actor.parameters()))


@pytest.mark.slow
def test_ippo_and_mappo_beat_random_moves_clearly_on_paper_n2(tmp_path):
    """2,048 episodes (4 updates of 512 episodes): both reach half of the way from random moves to the
    joint optimum, where random moves score 0 and the optimum 1 (measured: 0.79 for both, seed 0)."""
    for kind in ("ippo", "mappo"):
        cfg = experiment.resolve("configs/paper_n2.toml", agent=kind, episodes=2048)
        cfg.train.figures = False
        assert experiment.run(cfg, tmp_path / kind, quiet=True) is True
        s = json.loads((tmp_path / kind / "summary.json").read_text())["learners"][kind]
        assert s["normalised_score"] >= 0.5, (kind, s["normalised_score"])
        assert s["landed"] and s["collisions"] == 0


def test_the_registry_knows_both_with_their_checkpoint_files():
    assert {"ippo", "mappo"} <= set(registry.names())
    assert registry.get("mappo").checkpoint == "torch"
    from uavbs_marl import rundir
    assert {"ippo.pt", "mappo.pt"} <= set(rundir.checkpoint_files())
    assert np.isfinite(sum(registry.get("mappo").memory(Scenario.paper().with_n_uavs(2), MAPPOConfig(),
                                                          experiment.resolve(TINY).env).values()))
