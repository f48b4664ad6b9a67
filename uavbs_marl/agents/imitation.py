"""Learning from the expert: behaviour cloning (`bc`) and DAgger (`dagger`, Ross, Gordon and Bagnell 2011).

The expert (`references.experts`: exact for one or two UAVs, a best response from three) gives, for every state of
the batched world, each UAV's set of optimal actions. This module never imports it: agents/ and references/ stay
apart (tests/test_imports.py). The library layer (`experiment.make_learner`) passes the learner a factory,
``expert(n_uavs, association) -> expert``, and the learner asks the expert it makes for ``labels(world)``; a
learner built without one (to be evaluated) flies and loads, and refuses only to train.

One learner class, read top to bottom:

1. **Rounds.** A round flies n_envs whole episodes in lockstep on the compiled `World` (the config's map, or a
   family's training maps: `envs.pool.MapPool`). At each step every UAV's move is the expert's with probability
   beta, else the learner's own greedy move; then, with probability `perturb`, a uniformly random allowed move
   instead (the states off the expert's flights). `bc`: beta = 1 (the expert's states, perturbed). `dagger`:
   beta_i = beta_start beta_decay^i in round i, so the learner soon flies its own flights and the expert labels
   the states it leads to.
2. **Labels and the aggregate.** Every visited state is labelled by the expert (its optimal set per UAV) and
   appended, with the observation, the action mask and the map seed, to the aggregate (the last `aggregate_size`
   env steps). The aggregate is saved in the checkpoint: a resumed run trains on the same rows.
3. **Training.** `gradient_steps` Adam steps on minibatches drawn uniformly from the aggregate. The loss is
   set_weight times the negative log of the probability the policy gives the optimal set,
   -log sum_{a optimal} pi(a | o), with the masked moves at probability 0 (where moves tie, any optimal move is
   right), plus regret_weight times the expected regret sum_a pi(a | o) regret(a) (cost-sensitive, AggreVaTe:
   Ross and Bagnell 2014; the expert's regrets, `references.experts`, in steps of the optimum's mean reward, kept
   in the aggregate). The set may take in the near-ties: every move of regret <= `tolerance`. Why: on
   family_uniform_n1 the 20 m altitude dominates 1 m cells, so many moves differ in Q by a millionth of the
   flight's value; a 0/1 target between them is arbitrary and costs the network its capacity, where the regret
   loss spends it on the moves that lose (docs/studies/dagger.md).

The network is PPO's actor (`ppo.GroupMLP`, on `encoder.MapEncoder`'s features for a map view, a one-hot UAV id
with shared parameters), so that PPO could start from it. The policy is its most likely allowed move.

Metrics per episode (`METRICS`): the flown episodes' mean_sum_rate, return, safety, bumps and collisions (flights
of the mixture, not the greedy policy: the run's evaluation scores that); epsilon: the share of moves the expert
made (beta, for dagger); step_size: Adam's; loss: the round's mean loss. `accuracy` (summary.json): the share of
the round's visited UAV steps where the learner's greedy move was optimal, before the round's training;
`regret` (summary.json): the mean regret of those greedy moves (steps of the optimum's mean reward lost per move:
by the performance difference lemma, the sum over a flight is the flight's shortfall from the optimum).
"""

from __future__ import annotations

import time
from dataclasses import asdict

import numpy as np
import torch

from .. import checkpoint
from ..envs.pool import map_signature, pool_world, start_rollout
from ..envs.world import N_ACTIONS, World, map_shape, observation_size
from ..validation import ConfigError, check_bool, check_int, from_table, to_table
from .adam import Adam
from .dqn import torch_setup
from .encoder import MapEncoder, map_network
from .hyperparams import BCConfig, DAggerConfig
from .learner import METRICS, TrainingInterrupted
from .ppo import GroupMLP, masked_log_probs

# keys added to BCConfig after checkpoints were shipped, at the values those checkpoints trained with
LATER_KEYS = {"set_weight": 1.0, "regret_weight": 0.0, "tolerance": 0.0, "rate_sharpen": 1.0}
ROLLOUT_STREAM = 0x696D6974  # "imit": the mixture's and the perturbation's generator is (seed, ROLLOUT_STREAM)


def optimal_set_loss(logp: torch.Tensor, optimal: torch.Tensor) -> torch.Tensor:
    """-mean log sum_{a in optimal} pi(a): logp [..., 4] masked log-probabilities, optimal bool [..., 4]."""
    return -torch.logsumexp(logp.masked_fill(~optimal, float("-inf")), dim=-1).mean()


def regret_loss(logp: torch.Tensor, regret: torch.Tensor) -> torch.Tensor:
    """mean sum_a pi(a) regret(a): logp [..., 4] masked log-probabilities, regret [..., 4] (inf where masked:
    probability 0 there, so those count 0)."""
    return (logp.exp() * torch.nan_to_num(regret, posinf=0.0)).sum(-1).mean()


def imitation_loss(logp, optimal, regret, set_weight: float, regret_weight: float, tolerance: float):
    """set_weight optimal_set_loss (the set widened to regret <= tolerance) + regret_weight regret_loss."""
    loss = logp.new_zeros(())
    if set_weight:
        target = optimal | (regret <= tolerance) if tolerance > 0 else optimal
        loss = loss + set_weight * optimal_set_loss(logp, target)
    if regret_weight:
        loss = loss + regret_weight * regret_loss(logp, regret)
    return loss


def power_(x: torch.Tensor, p: float) -> torch.Tensor:
    """x ** p in place; an integer p by repeated squaring (measured 3.7 times faster than pow_ on a minibatch's
    rates channel, the same values to float32 rounding)."""
    if p != int(p) or not 1 <= p <= 64:
        return x.pow_(p)
    n, base, out = int(p), x.clone(), None
    while n:
        if n & 1:
            out = base.clone() if out is None else out.mul_(base)
        n >>= 1
        if n:
            base.mul_(base)
    return x.copy_(out)


class Aggregate:
    """The labelled env steps, a ring of `size` rows: observations [N, D] (float16 for a map view: 0/1 cells,
    counts and rates in [0, 1]), action masks and optimal sets [N, 4], the regrets [N, 4] (float32, inf where
    masked), the map seed of each row."""

    def __init__(self, size: int, n_uavs: int, obs_dim: int, map_view: bool, n_actions: int = N_ACTIONS):
        self.size, self.count, self.head = size, 0, 0
        dtype = torch.float16 if map_view else torch.float32
        self.obs = torch.zeros(size, n_uavs, obs_dim, dtype=dtype)
        self.mask = torch.zeros(size, n_uavs, n_actions, dtype=torch.bool)
        self.optimal = torch.zeros(size, n_uavs, n_actions, dtype=torch.bool)
        self.regret = torch.zeros(size, n_uavs, n_actions, dtype=torch.float32)
        self.seed = torch.zeros(size, dtype=torch.int64)

    def add(self, obs: np.ndarray, mask: np.ndarray, optimal: np.ndarray, regret: np.ndarray,
            seeds: np.ndarray) -> None:
        n = len(obs)
        rows = (self.head + torch.arange(n)) % self.size
        self.obs[rows] = torch.from_numpy(obs).to(self.obs.dtype)
        self.mask[rows] = torch.from_numpy(mask)
        self.optimal[rows] = torch.from_numpy(optimal)
        self.regret[rows] = torch.from_numpy(regret)
        self.seed[rows] = torch.from_numpy(np.asarray(seeds, dtype=np.int64))
        self.head = (self.head + n) % self.size
        self.count = min(self.count + n, self.size)

    def seeds(self) -> np.ndarray:
        """The map seeds of the rows held (a family's training split only: tests/test_imitation.py)."""
        return self.seed[: self.count].numpy()

    def state_dict(self) -> dict:
        n = self.count
        return {"count": n, "head": self.head, "obs": self.obs[:n].clone(), "mask": self.mask[:n].clone(),
                "optimal": self.optimal[:n].clone(), "regret": self.regret[:n].clone(), "seed": self.seed[:n].clone()}

    def load_state_dict(self, d: dict) -> None:
        n = int(d["count"])
        if n > self.size or d["obs"].shape[1:] != self.obs.shape[1:]:
            raise ValueError(f"the checkpoint's aggregate ({n} rows of {tuple(d['obs'].shape[1:])}) does not fit "
                             f"this learner's ({self.size} rows of {tuple(self.obs.shape[1:])})")
        self.count, self.head = n, int(d["head"])
        for name in ("obs", "mask", "optimal", "seed"):
            getattr(self, name)[:n] = d[name]
        if "regret" in d:
            self.regret[:n] = d["regret"]
        else:  # a checkpoint from before the regrets: the unit costs of its sets
            self.regret[:n] = torch.where(d["optimal"], 0.0, 1.0).masked_fill(~d["mask"], float("inf"))


class ImitationLearner:
    """`bc` or `dagger` (`dagger`) for the N UAVs of `scenario` (module docstring).

    Args:
        scenario, cfg: the `Scenario` and a `BCConfig` / `DAggerConfig`.
        association, reward_sharing: the world's modes (the expert values the team's sum rate; the reward only
            enters the metrics).
        observe_others: append the other UAVs' (x, y) to each UAV's observation (the position view).
        seed: seeds the weights, the minibatches, the mixture and the perturbations, the fading streams.
        device: "cpu", "cuda" or "auto".
        dagger: the learner flies, mixed with the expert by beta (else behaviour cloning: the expert flies).
        observation: "position", "map" or "map_centred" (`World.observations`).
        pool: an `envs.pool.MapPool`: fly its maps (else `scenario`).
        expert: the factory (n_uavs, association) -> expert (`references.experts.make_expert`); None: this
            learner flies and loads a checkpoint, but cannot train.
    """

    def __init__(self, scenario, cfg: BCConfig | None = None, association: str = "max_snr",
                 reward_sharing: str = "team", observe_others: bool = False, seed: int = 0, device: str = "cpu",
                 dagger: bool = False, observation: str = "position", pool=None, expert=None):
        self.dagger = check_bool("dagger", dagger)
        cls = type(cfg) if cfg is not None else (DAggerConfig if self.dagger else BCConfig)
        self.name = "dagger" if self.dagger else "bc"
        self.cfg = c = from_table(cls, to_table(cfg if cfg is not None else cls()), self.name)
        self.scenario = scenario
        self.association, self.reward_sharing = association, reward_sharing
        self.observe_others, self.seed, self.device = torch_setup(observe_others, seed, device, c.torch_threads)
        if c.set_weight == 0 and c.regret_weight == 0:
            raise ConfigError(f"{self.name}.set_weight", 0.0, "set_weight or regret_weight must be positive "
                              "(else there is no loss to train on)")
        self.view, self.pool = observation, pool
        self.world = pool_world(scenario, c.n_envs, association, reward_sharing, pool)
        self.expert = None if expert is None else expert(scenario.n_uavs, association)
        self.n_uavs = N = scenario.n_uavs
        W, H = scenario.width, scenario.height
        self.obs_dim = observation_size(N, self.observe_others, observation, W, H)
        self.n_nets = 1 if c.share_parameters else N
        self.actor_in = self.obs_dim + (N if c.share_parameters else 0)
        self.torch_gen = torch.Generator(device="cpu").manual_seed(self.seed)
        self.rng = np.random.default_rng([self.seed, ROLLOUT_STREAM])
        self.map_shape = shape = map_shape(W, H, observation == "map_centred")
        encoder = None if observation == "position" else MapEncoder(self.n_nets, shape, self.torch_gen,
                                                                     centred=observation == "map_centred")
        width = self.actor_in if encoder is None else encoder.out_size(self.actor_in)
        head = GroupMLP(self.n_nets, width, c.hidden, self.world.n_actions, 0.01, self.torch_gen, c.activation, c.fast_tanh)
        self.actor = map_network(encoder, head).to(self.device)
        self.optimizer = Adam(self.actor.parameters(), lr=c.lr, eps=1e-5)
        self.aggregate = Aggregate(c.aggregate_size, N, self.obs_dim, observation != "position",
                                   self.world.n_actions)
        self._eye = torch.eye(N, device=self.device)
        self.episode = 0
        self.rounds = 0
        self.world_seeded = False
        self.accuracy = float("nan")  # the last round's, before its training
        self.regret = float("nan")  # the last round's mean regret of the greedy moves, before its training
        # this process's seconds (not saved: the summary's time split) in the expert's labels, the rollout
        # (the world and the learner's own moves) and the gradient steps
        self.seconds = {"expert": 0.0, "rollout": 0.0, "fit": 0.0}

    # ---------------------------------------------------------------------------------------------
    # the network on [B, N, ...] per-UAV rows

    def _per_uav(self, x: torch.Tensor, B: int) -> torch.Tensor:
        if self.n_nets == 1:
            return x.reshape(B, self.n_uavs, *x.shape[2:])
        return x.transpose(0, 1)

    def _features(self, obs: torch.Tensor) -> torch.Tensor:
        """The network's input [G, M, D'] of observations [B, N, D]: float32 on the device, the rates sharpened,
        (a shared network) the one-hot id appended. One copy of the observations: written, converted, into the
        input, then sharpened in place (a minibatch of the float16 aggregate is 256 rows of 5,047 numbers)."""
        B, N, D = obs.shape
        if self.n_nets == 1:
            x = torch.empty(B, N, D + N, device=self.device)
            x[..., :D] = obs
            x[..., D:] = self._eye
        else:
            x = torch.empty(N, B, D, device=self.device)
            x.copy_(obs.transpose(0, 1))
        p = self.cfg.rate_sharpen
        if p != 1 and self.view != "position":
            C, W, H = self.map_shape
            cells = W * H
            rates = x[..., 2 * cells: 3 * cells]  # envs.world.MAP_CHANNELS[2]
            power_(rates.clamp_(min=0.0), p)
        return x.reshape(1, B * N, -1) if self.n_nets == 1 else x

    def log_probs(self, obs: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Masked log pi [B, N, 4] of observations [B, N, D] and masks [B, N, 4]."""
        logits = self._per_uav(self.actor(self._features(obs)), obs.shape[0])
        return masked_log_probs(logits, mask.to(self.device))

    def policy(self, world: World) -> np.ndarray:
        """The most likely allowed move of each UAV [B, N] in `world` (a `rollout` policy: deterministic)."""
        if world.n_uavs != self.n_uavs:
            raise ValueError(f"the world has {world.n_uavs} UAVs, the learner {self.n_uavs}")
        with torch.no_grad():
            obs = torch.from_numpy(world.observations(self.observe_others, self.view))
            mask = torch.from_numpy(world.action_masks().astype(bool))
            return self.log_probs(obs, mask).argmax(-1).cpu().numpy()

    # ---------------------------------------------------------------------------------------------
    # training

    def beta(self) -> float:
        """The share of moves the expert makes in the next round."""
        return self.cfg.beta_start * self.cfg.beta_decay ** self.rounds if self.dagger else 1.0

    def train(self, n_episodes: int, should_stop=None) -> dict[str, np.ndarray]:
        """Train the next `n_episodes` (rounded up to a multiple of n_envs): rounds of a rollout, its labels and
        gradient_steps steps. One value per episode of each of `METRICS`. `should_stop` is asked before every
        batched step and gradient step (then `TrainingInterrupted`: reload the last checkpoint)."""
        if self.expert is None:
            raise RuntimeError(f"{self.name} learns from the expert: build it through uavbs_marl.experiment "
                               f"(experiment.make_learner), which gives it references.experts.make_expert")
        c = self.cfg
        n_episodes = check_int("n_episodes", n_episodes, 0, 10**9)
        B = c.n_envs
        n_rounds = -(-n_episodes // B)
        logs = {k: np.zeros(n_rounds * B) for k in METRICS}
        for r in range(n_rounds):
            beta = self.beta()
            t0 = time.perf_counter()
            episode_logs = self._collect(beta, should_stop)
            t1 = time.perf_counter()
            loss = self._fit(should_stop)
            self.seconds["rollout"] += t1 - t0
            self.seconds["fit"] += time.perf_counter() - t1
            s = slice(r * B, (r + 1) * B)
            for k, v in episode_logs.items():
                logs[k][s] = v
            logs["epsilon"][s] = beta
            logs["step_size"][s] = c.lr
            logs["loss"][s] = loss
            self.episode += B
            self.rounds += 1
        return logs

    def _collect(self, beta: float, should_stop) -> dict[str, np.ndarray]:
        """One round's rollout of B episodes, every state labelled into the aggregate; the episodes' metrics."""
        c, world, T, B, N = self.cfg, self.world, self.scenario.flight_time, self.cfg.n_envs, self.n_uavs
        self.world_seeded = start_rollout(world, self.pool, self.seed, self.world_seeded)
        seeds_of_slots = np.asarray(self.pool.seeds if self.pool is not None else [0], dtype=np.int64)
        sum_rate, safety, bumps, coll = (np.zeros(B) for _ in range(4))
        ret = np.zeros((B, N))
        right, lost, expert_s = 0, 0.0, 0.0
        for _ in range(T):
            if should_stop is not None and should_stop():
                raise TrainingInterrupted(f"stopped inside the rollout of episodes {self.episode}.."
                                          f"{self.episode + B - 1}")
            obs = world.observations(self.observe_others, self.view)
            mask = world.action_masks().astype(bool)
            t0 = time.perf_counter()
            expert_moves, optimal, regret = self.expert.labels(world, regrets=True)
            expert_s += time.perf_counter() - t0
            with torch.no_grad():
                own = self.log_probs(torch.from_numpy(obs), torch.from_numpy(mask)).argmax(-1).cpu().numpy()
            own_index = (np.arange(B)[:, None], np.arange(N)[None], own)
            right += int(optimal[own_index].sum())
            lost += float(np.nan_to_num(regret[own_index], posinf=0.0).sum())
            # the mixture, then the perturbation: both drawn whatever beta, so the stream does not depend on it
            use_expert = self.rng.random((B, N)) < beta
            moves = np.where(use_expert, expert_moves, own)
            perturbed = self.rng.random((B, N)) < c.perturb
            choice = (self.rng.random((B, N, world.n_actions)) * mask).argmax(-1)  # a uniform allowed move
            moves = np.where(perturbed & mask.any(-1), choice, moves)
            self.aggregate.add(obs, mask, optimal, regret, seeds_of_slots[world.state.map])
            out = world.step(moves.astype(np.int64))
            ret += out.reward
            sum_rate += out.link_rate.sum(axis=(1, 2))
            safety += out.safety.sum(axis=1)
            bumps += out.bump.sum(axis=1)
            coll += out.collide.sum(axis=1)
        self.accuracy = right / (T * B * N)
        self.regret = lost / (T * B * N)
        self.seconds["expert"] += expert_s
        self.seconds["rollout"] -= expert_s
        return {"mean_sum_rate": sum_rate / T, "return": ret.mean(axis=1), "safety": safety, "bumps": bumps,
                "collisions": coll}

    def _fit(self, should_stop) -> float:
        """gradient_steps Adam steps on minibatches of the aggregate; the mean loss (nan with none)."""
        c, agg = self.cfg, self.aggregate
        losses = []
        for _ in range(c.gradient_steps):
            if should_stop is not None and should_stop():
                raise TrainingInterrupted("stopped inside the training of a round")
            rows = torch.randint(0, agg.count, (c.batch_size,), generator=self.torch_gen)
            # index_select: measured 9 times faster than obs[rows] on the float16 aggregate's rows
            logp = self.log_probs(agg.obs.index_select(0, rows), agg.mask.index_select(0, rows))
            loss = imitation_loss(logp, agg.optimal.index_select(0, rows).to(self.device),
                                  agg.regret.index_select(0, rows).to(self.device),
                                  c.set_weight, c.regret_weight, c.tolerance)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            losses.append(float(loss.detach()))
        return float(np.mean(losses)) if losses else float("nan")

    # ---------------------------------------------------------------------------------------------
    # checkpoints

    def signature(self) -> dict:
        return {"learner": self.name, "scenario": self.scenario.to_dict(), "cfg": asdict(self.cfg),
                "association": self.association, "reward_sharing": self.reward_sharing,
                "observe_others": self.observe_others, "n_nets": self.n_nets, "actor_in": self.actor_in,
                **map_signature(self.view, self.pool)}

    def state_dict(self) -> dict:
        """Everything a resumed run needs to continue exactly like an uninterrupted one, the aggregate included."""
        return {"signature": self.signature(), "episode": self.episode, "rounds": self.rounds,
                "accuracy": self.accuracy, "regret": self.regret, "actor": self.actor.state_dict(), "optimizer": self.optimizer.state_dict(),
                "torch_gen": self.torch_gen.get_state(), "rng": self.rng.bit_generator.state,
                "world": {"rng": torch.from_numpy(self.world.state.rng.view(np.int64).copy()),
                          "seeded": self.world_seeded},
                "pool": None if self.pool is None else self.pool.state_dict(),
                "aggregate": self.aggregate.state_dict()}

    def load_state_dict(self, d: dict) -> None:
        """Restore a `state_dict`; refuses one of another learner, scenario, configuration or shape."""
        if not isinstance(d, dict) or "signature" not in d:
            raise ValueError(f"not a {self.name} checkpoint (no 'signature' entry)")
        mine, theirs = self.signature(), dict(d["signature"])
        if isinstance(theirs.get("cfg"), dict):  # a checkpoint from before these keys: it trained as their defaults
            theirs["cfg"] = {**LATER_KEYS, **theirs["cfg"]}
        diff = checkpoint.signature_diff(mine, theirs)
        if diff:
            raise ValueError(f"checkpoint does not match this learner: {', '.join(diff)} differ")
        self.episode, self.rounds = int(d["episode"]), int(d["rounds"])
        self.accuracy = float(d["accuracy"])
        self.regret = float(d.get("regret", float("nan")))
        self.actor.load_state_dict(d["actor"])
        self.optimizer.load_state_dict(d["optimizer"])
        self.torch_gen.set_state(d["torch_gen"])
        self.rng.bit_generator.state = d["rng"]
        self.world.set_rng_state(d["world"]["rng"].numpy().view(np.uint64))
        self.world_seeded = bool(d["world"]["seeded"])
        if self.pool is not None:
            self.pool.load_state_dict(d["pool"], self.world)
        self.aggregate.load_state_dict(d["aggregate"])
