"""Value decomposition: VDN (Sunehag et al., 2018) and QMIX (Rashid et al., 2018) on the batched world.

Centralised training, decentralised execution. Each UAV n keeps the DQN's Q-net Q_n(o_n, a_n) on its
own observation (the same `QNets`: one per UAV, or one shared) and acts greedily on it alone; only
training sees the team. The team's value is a mix of the per-UAV values of the actions taken,

    VDN:   Q_tot(o, a)    = sum_n Q_n(o_n, a_n)
    QMIX:  Q_tot(o, a; s) = mix(Q_1(o_1, a_1), ..., Q_N(o_N, a_N); s)

where QMIX's mixer is a small network whose weights come from hypernetworks of the global state s
(`World.global_state`, the PettingZoo env's `state()`: every UAV's normalised (x, y), then t / T) and
pass through abs(), so dQ_tot / dQ_n >= 0: the argmax of Q_tot is every UAV's own argmax, and the
greedy decentralised flight is the greedy team flight. One TD error on Q_tot trains all nets,

    y = r_team + gamma * mix^target(max_a Q_1^target(o'_1, a), ..., max_a Q_N^target(o'_N, a); s')

with the reward alone at t = T (the step that ends the episode; t / T in the observation keeps the
problem Markov). Double DQN picks each UAV's next action with its online net instead.

The team reward r_team is the total sum rate of the step (every served link once) minus every UAV's
penalties (boundary, safety, collision): the paper's single-UAV reward for the team as one agent, so
N = 1 is the DQN exactly, and each UAV's penalty costs the team what it costs an independent learner.
It is the sum of the UAVs' `own` rewards (their served rates add up to the sum rate), so the world is
stepped with reward_sharing "own" and r_team is the sum over UAVs. Not the sum over UAVs of the
world's `team` reward: that counts the sum rate N times and makes the penalties N times cheaper.

The mixers say what they need: `needs_state` (VDN's sum: False, QMIX's hypernetworks: True) decides
whether the global states are computed in the rollouts, stored in the replay memory and given to the
mix; `build(cfg, n_uavs, state_dim, generator)` makes one from the learner's config.

The rest is the DQN's (`agents/dqn.py`'s `QCore`, held as `self.core`): the networks, the epsilon and
step-size schedules, the replay memory (one row per environment and step: the N observations and
actions, r_team, and s and s' when the mixer needs them), the batched collection loop and the
checkpoint contents, so a resumed run is bit-identical.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ..envs.world import World
from ..validation import ConfigError, from_table, to_table
from .dqn import QCore
from .hyperparams import QMIXConfig, VDNConfig

# --------------------------------------------------------------------------------------------------
# The mixers: [M, N] per-UAV values and [M, S] states -> [M] team values
#
# Each says whether it reads the state (`needs_state`: the learner stores and passes states only then)
# and builds itself from the learner's config (`build`, called by `QCore` with its torch generator,
# right after the Q-nets are drawn from it).
# --------------------------------------------------------------------------------------------------


class SumMixer(torch.nn.Module):
    """VDN: Q_tot = sum_n Q_n (no parameters; the state is not used)."""

    needs_state = False

    @classmethod
    def build(cls, cfg, n_uavs: int, state_dim: int, generator: torch.Generator) -> SumMixer:
        return cls()

    def forward(self, q: torch.Tensor, state: torch.Tensor | None = None) -> torch.Tensor:
        return q.sum(-1)


def _linear(n_in: int, n_out: int, generator: torch.Generator) -> torch.nn.Linear:
    """nn.Linear initialised as torch does (uniform in +-1/sqrt(fan_in)), but from `generator`, so the
    weights follow the learner's seed and not torch's global RNG."""
    layer = torch.nn.utils.skip_init(torch.nn.Linear, n_in, n_out)
    bound = 1.0 / math.sqrt(n_in)
    with torch.no_grad():
        layer.weight.copy_((torch.rand(n_out, n_in, generator=generator) * 2 - 1) * bound)
        layer.bias.copy_((torch.rand(n_out, generator=generator) * 2 - 1) * bound)
    return layer


def _hypernet(n_in: int, n_out: int, hidden: int, generator: torch.Generator) -> torch.nn.Module:
    if hidden == 0:
        return _linear(n_in, n_out, generator)
    return torch.nn.Sequential(_linear(n_in, hidden, generator), torch.nn.ReLU(), _linear(hidden, n_out, generator))


class QMixer(torch.nn.Module):
    """QMIX's monotonic mixer: Q_tot = w2(s) . elu(W1(s) q + b1(s)) + V(s), W1 and w2 >= 0 elementwise.

    The hypernetworks W1, w2 (abs of their output), b1 (linear) and V (two layers) read the global
    state s, so the mix may weigh the UAVs differently in different states, but Q_tot never falls
    when one UAV's Q rises."""

    needs_state = True

    @classmethod
    def build(cls, cfg, n_uavs: int, state_dim: int, generator: torch.Generator) -> QMixer:
        return cls(n_uavs, state_dim, cfg.mixing_embed, cfg.hypernet_hidden, generator)

    def __init__(self, n_uavs: int, state_dim: int, embed: int, hyper_hidden: int, generator: torch.Generator):
        super().__init__()
        self.n_uavs, self.embed = n_uavs, embed
        self.hyper_w1 = _hypernet(state_dim, n_uavs * embed, hyper_hidden, generator)
        self.hyper_b1 = _linear(state_dim, embed, generator)
        self.hyper_w2 = _hypernet(state_dim, embed, hyper_hidden, generator)
        self.hyper_v = torch.nn.Sequential(_linear(state_dim, embed, generator), torch.nn.ReLU(),
                                           _linear(embed, 1, generator))

    def forward(self, q: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        M = q.shape[0]
        w1 = self.hyper_w1(state).abs().view(M, self.n_uavs, self.embed)
        b1 = self.hyper_b1(state).view(M, 1, self.embed)
        hidden = torch.nn.functional.elu(torch.bmm(q.reshape(M, 1, self.n_uavs), w1) + b1)  # [M, 1, E]
        w2 = self.hyper_w2(state).abs().view(M, self.embed, 1)
        return (torch.bmm(hidden, w2).view(M) + self.hyper_v(state).view(M))


# --------------------------------------------------------------------------------------------------
# The learner
# --------------------------------------------------------------------------------------------------

# the type of the config chooses the learner: its name (the TOML table, the signature's "learner") and its mixer
MIXERS = {VDNConfig: ("vdn", SumMixer), QMIXConfig: ("qmix", QMixer)}


class ValueDecompositionLearner:
    """VDN (cfg a `VDNConfig`) or QMIX (a `QMIXConfig`) for the N UAVs of `scenario`.

    The interface is `DQNLearner`'s: `train(n)` returns the same per-episode metrics (return: the
    undiscounted team return of r_team), `policy` is a `rollout` policy (each UAV's greedy action on
    its own observation), `state_dict` / `load_state_dict` resume exactly.

    Args:
        scenario: the `Scenario` to learn on (its `fading` flag decides sampled or expected rewards).
        cfg: a `VDNConfig` or a `QMIXConfig` (None: `VDNConfig()`).
        association: the world's association mode (see `World`).
        reward_sharing: must be "team" (these learners learn from the team reward; the argument
            exists so every learner is built alike).
        observe_others: append the other UAVs' (x, y) to each UAV's observation.
        seed: seeds the weights, the exploration, the replay sampling and the fading streams.
        device: "cpu", "cuda" or "auto" (cuda if available).

    The networks, the mixer, memory, generators and counters are in `self.core` (a `QCore`); this
    class is the team's TD target and update, and what it stores of a step.
    """

    def __init__(self, scenario, cfg: VDNConfig | QMIXConfig | None = None, association: str = "max_snr",
                 reward_sharing: str = "team", observe_others: bool = False, seed: int = 0, device: str = "cpu"):
        cfg = VDNConfig() if cfg is None else cfg
        if type(cfg) not in MIXERS:
            raise TypeError(f"cfg must be a VDNConfig or a QMIXConfig, got {type(cfg).__name__}")
        if reward_sharing != "team":
            raise ConfigError("reward_sharing", reward_sharing,
                              "'team': VDN and QMIX learn from the team reward "
                              "(the sum rate less every UAV's penalties)")
        self.name, mixer = MIXERS[type(cfg)]
        self.cfg = from_table(type(cfg), to_table(cfg), self.name)  # validates every field, errors name [vdn] / [qmix]
        # stepped with "own" rewards: their sum over the UAVs is r_team (see the module docstring)
        self.core = QCore(scenario, self.cfg, association, "team", "own", observe_others, seed, device, mixer=mixer)

    # the trainer, the evaluator and the benchmarks read these of any Q-learner
    episode = property(lambda self: self.core.episode, doc="episodes trained so far")
    grad_steps = property(lambda self: self.core.grad_steps, doc="gradient steps taken so far")
    sample_gen = property(lambda self: self.core.sample_gen, doc="the replay-sampling generator (on the device)")

    # ---------------------------------------------------------------------------------------------
    # acting (decentralised: each UAV on its own observation)

    def policy(self, world: World) -> np.ndarray:
        """Greedy actions [B, N] for the current state of `world` (a `rollout` policy)."""
        return self.core.policy(world)

    def q_values(self, obs: np.ndarray, uav: int = 0) -> np.ndarray:
        """Q-values [..., 4] of UAV `uav` for observations [..., D] (normalised as World.observations)."""
        return self.core.q_values(obs, uav)

    # ---------------------------------------------------------------------------------------------
    # learning (centralised: one TD error on Q_tot)

    def td_target(self, rew, next_obs, done, next_state=None) -> torch.Tensor:
        """r_team + gamma * (1 - done) * mix^target(max_a Q_n^target(o'_n, a); s'): [M].

        Each UAV's next action is the argmax of its target net (or of its online net: Double DQN).
        `next_state`: for a mixer that `needs_state` (VDN's sum ignores it)."""
        core = self.core
        q = core.q
        with torch.no_grad():
            x = q.inputs(next_obs)
            q_next = core.q_target(x)
            if self.cfg.double_dqn:
                v_next = q_next.gather(-1, q(x).argmax(-1, keepdim=True)).squeeze(-1)
            else:
                v_next = q_next.max(-1).values
            v_tot = core.mixer_target(q.per_uav(v_next, core.n_uavs), next_state)
            return rew + self.cfg.gamma * (1.0 - done) * v_tot

    def q_tot(self, obs, act, state=None) -> torch.Tensor:
        """The online mix of the taken actions' values, [M] (with the graph, for the loss)."""
        core = self.core
        q = core.q.per_uav(core.q(core.q.inputs(obs)), core.n_uavs)  # [M, N, 4]
        return core.mixer(q.gather(-1, act.unsqueeze(-1)).squeeze(-1), state)

    def gradient_step(self, obs, act, rew, next_obs, done, state=None, next_state=None) -> float:
        """One Adam step on a minibatch: obs/next_obs [M, N, D], act [M, N], rew/done [M], states [M, S]."""
        y = self.td_target(rew, next_obs, done, next_state)
        q_tot = self.q_tot(obs, act, state)
        if self.cfg.loss == "huber":
            loss = torch.nn.functional.smooth_l1_loss(q_tot, y)
        else:
            loss = torch.nn.functional.mse_loss(q_tot, y)
        self.core.step(loss)  # Adam, then the Q-nets' and the mixer's target copies every target_every steps
        return float(loss.detach())

    def _store(self, obs, act, out, next_obs, done: bool, state, next_state) -> np.ndarray:
        team = out.reward.sum(axis=1)  # the "own" rewards add up to r_team
        rows = dict(obs=obs, act=act, rew=team, next_obs=next_obs, done=done)
        if self.core.mixer.needs_state:  # the rollouts computed them for it (else both are None)
            rows.update(state=state, next_state=next_state)
        self.core.memory.add(**rows)
        return team[:, None]

    def _learn(self) -> float:
        return self.gradient_step(**self.core.memory.sample(self.cfg.batch_size, self.core.sample_gen))

    def train(self, n_episodes: int, should_stop=None) -> dict[str, np.ndarray]:
        """Train the next `n_episodes` (rounded up to a multiple of n_envs). One value per episode of
        each of `METRICS` (see `dqn.QCore.rollouts`); return is the team return of r_team."""
        return self.core.rollouts(n_episodes, self._store, self._learn, should_stop=should_stop)

    # ---------------------------------------------------------------------------------------------
    # checkpoints

    def _signature(self) -> dict:
        return {"learner": self.name, **self.core.signature()}

    def state_dict(self) -> dict:
        """Everything a resumed run needs to continue exactly like an uninterrupted one (the mixer and
        its target copy included)."""
        return {"signature": self._signature(), **self.core.state_dict()}

    def load_state_dict(self, d: dict) -> None:
        """Restore a `state_dict`; refuses one of another learner, scenario, configuration or shape."""
        self.core.load_state_dict(d, self._signature(), self.name.upper())
