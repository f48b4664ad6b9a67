"""Independent DQN, the paper's Q-net (Sections IV-B and V-B), in torch.

One learner, read top to bottom:

1. `DQNConfig` (in hyperparams.py, which loads without torch): every hyperparameter, with its check and
   the reason for its value.
2. `QNets`: G multilayer perceptrons (x, y, t [, others' x, y]) -> 100 -> 100 -> 4 Q-values, stored as
   stacked weight tensors and evaluated with batched matrix products, so the N independent learners
   of N UAVs cost one forward pass (G = N; G = 1 with `share_parameters`).
3. `QCore`: what every Q-learner on the batched world shares, held by each (DQN here, VDN and QMIX in
   `value_decomposition.py`) as `self.core`: the world, the networks and their target copies, the
   optimizer, the replay memory, the counters and the three generators, with the epsilon-greedy
   collection loop (`rollouts`: the schedules and the per-episode metrics), the optimizer step with
   the target copies, and the checkpoint contents. A learner is what is left: its TD target, its
   loss and what it stores of a step.
4. `DQNLearner`: collects experience from `n_envs` environments of the batched `World` in lockstep
   with epsilon-greedy actions, stores it in a `ReplayMemory`, and takes gradient steps on the TD
   error against a target network (Mnih et al., 2015), Adam with the paper's decaying step size.

Episodes: all B = `n_envs` episodes of a batched rollout start together and end together at t = T,
so the episode counter advances by B per rollout and environment b of the rollout that starts at
episode e plays episode e + b (its epsilon is `epsilon(e + b, episodes, 14)`). The step size is set
once per rollout, `step_size(e, episodes, 0.005, 0.00005, 5)`.

Terminal: the step that reaches t = T ends the episode; its target is the reward alone (no bootstrap).
Because t / T is part of the observation, the problem is Markov and the Q-values may (and must)
depend on the time left.

Determinism: on the CPU, one seed gives the same numbers run after run (torch's CPU kernels used here
are deterministic for a fixed thread count; the learner sets `torch_threads`). All randomness comes
from three seeded generators that travel with `state_dict`: numpy (exploration), torch (weights,
replay sampling) and the world's fading streams.
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict

import numpy as np
import torch

from .. import checkpoint
from ..envs.pool import map_signature, pool_world, start_rollout
from ..envs.world import World, map_shape, observation_size
from ..validation import check_bool, check_int, from_table, to_table
from .adam import Adam
from .encoder import MapEncoder
from .hyperparams import DQNConfig
from .learner import METRICS, TrainingInterrupted
from .replay import ReplayMemory
from .schedules import epsilon as epsilon_schedule
from .schedules import step_size as step_size_schedule

# --------------------------------------------------------------------------------------------------
# The networks
# --------------------------------------------------------------------------------------------------


class QNets(torch.nn.Module):
    """G independent MLPs D -> hidden -> hidden -> A (ReLU), evaluated together; A = n_actions, the scenario's
    action count (4, the paper's; 5 with hover).

    forward(x [G, M, D]) -> [G, M, A]. Weights are stacked [G, fan_in, fan_out]; each network is
    initialised like torch.nn.Linear (uniform in +-1/sqrt(fan_in) for weights and biases).
    """

    def __init__(self, n_nets: int, n_in: int, hidden: int, generator: torch.Generator, n_actions: int = 4):
        super().__init__()
        sizes = [(n_in, hidden), (hidden, hidden), (hidden, n_actions)]
        self.weights = torch.nn.ParameterList()
        self.biases = torch.nn.ParameterList()
        for fan_in, fan_out in sizes:
            bound = 1.0 / math.sqrt(fan_in)
            w = (torch.rand(n_nets, fan_in, fan_out, generator=generator) * 2 - 1) * bound
            b = (torch.rand(n_nets, 1, fan_out, generator=generator) * 2 - 1) * bound
            self.weights.append(torch.nn.Parameter(w))
            self.biases.append(torch.nn.Parameter(b))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        w, b = self.weights, self.biases
        h = torch.baddbmm(b[0], x, w[0]).relu()
        h = torch.baddbmm(b[1], h, w[1]).relu()
        return torch.baddbmm(b[2], h, w[2])

    @property
    def n_nets(self) -> int:
        return self.weights[0].shape[0]

    def inputs(self, x: torch.Tensor) -> torch.Tensor:
        """[M, N, ...] per-UAV rows -> [G, M', ...] network inputs (shared net: all M * N rows through it)."""
        if self.n_nets == 1:
            return x.reshape(1, -1, *x.shape[2:])
        return x.transpose(0, 1)

    def per_uav(self, y: torch.Tensor, n_uavs: int) -> torch.Tensor:
        """The inverse of `inputs`: [G, M', ...] -> [M, N, ...]."""
        if self.n_nets == 1:
            return y.reshape(-1, n_uavs, *y.shape[2:])
        return y.transpose(0, 1)


class MapQNets(QNets):
    """QNets on `encoder.MapEncoder`'s features of a map observation (`env.observation` "map" or "map_centred")."""

    def __init__(self, n_nets: int, shape: tuple[int, int, int], n_in: int, hidden: int, generator: torch.Generator,
                 centred: bool = False, n_actions: int = 4):
        encoder = MapEncoder(n_nets, shape, generator, centred)
        super().__init__(n_nets, encoder.out_size(n_in), hidden, generator, n_actions)
        self.encoder = encoder

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(self.encoder(x))


def resolve_device(device: str) -> torch.device:
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device not in ("cpu", "cuda"):
        raise ValueError(f"device = {device!r}: must be 'cpu', 'cuda' or 'auto'")
    if device == "cuda" and not torch.cuda.is_available():
        raise ValueError("device = 'cuda': no CUDA device is available (use 'cpu' or 'auto')")
    return torch.device(device)


def torch_setup(observe_others, seed, device: str, torch_threads: int) -> tuple[bool, int, torch.device]:
    """What every torch learner (the DQN family, PPO, the imitation learners) checks and sets on construction:
    (observe_others, seed, device), and torch's threads where `torch_threads` asks (process-wide)."""
    observe_others = check_bool("observe_others", observe_others)
    seed = check_int("seed", seed, 0, 2**63 - 1)
    device = resolve_device(device)
    if torch_threads:
        torch.set_num_threads(torch_threads)
    return observe_others, seed, device


# --------------------------------------------------------------------------------------------------
# What every Q-learner on the batched world shares
# --------------------------------------------------------------------------------------------------


class QCore:
    """The state and the loops DQN, VDN and QMIX share; each learner holds one as `self.core`.

    It owns the validated `cfg` (the learner's dataclass), the modes, the seed and the device, the
    batched world (stepped with `world_reward_sharing`), the counters (episode, grad_steps, env_steps),
    the three seeded generators (torch for the weights, torch for the replay sampling, numpy for the
    exploration), the per-UAV networks `q` with their frozen target copy, an optional `mixer` with its
    target copy, the Adam optimizer over both and the replay memory. What stays the learner's is what
    makes it that learner: its TD target, its loss, and what it stores of a step (`store` and `learn`,
    handed to `rollouts`).

    `mixer`: None (the independent DQN: each UAV learns from its own reward) or a mixer class (VDN's
    `SumMixer`, QMIX's `QMixer`) with `build(cfg, n_uavs, state_dim, generator)` and `needs_state`.
    With a mixer, a replay row holds one team reward, and the global states before and after the
    step when the mixer says it needs them; its weights are drawn from the torch generator right
    after the Q-nets', and its parameters follow theirs in the optimizer.
    """

    def __init__(self, scenario, cfg, association: str, reward_sharing: str, world_reward_sharing: str,
                 observe_others: bool, seed: int, device: str, mixer=None, observation: str = "position", pool=None):
        self.cfg = c = cfg
        self.view, self.pool = observation, pool
        self.scenario = scenario
        self.association = association
        self.reward_sharing = reward_sharing  # the learner's mode, for the signature
        self.observe_others, self.seed, self.device = torch_setup(observe_others, seed, device, c.torch_threads)
        self.world = pool_world(scenario, c.n_envs, association, world_reward_sharing, pool)
        self.n_uavs = N = scenario.n_uavs
        W, H = scenario.width, scenario.height
        self.obs_dim = D = observation_size(N, self.observe_others, observation, W, H)
        self.state_dim = S = self.world.global_state().shape[1]  # 2 N + 1
        self.n_nets = 1 if c.share_parameters else N
        self.episode = 0
        self.grad_steps = 0
        self.env_steps = 0  # batched env steps taken (drives train_every)
        self.world_seeded = False  # the first rollout seeds the fading streams, the later ones continue them
        self.torch_gen = torch.Generator(device="cpu").manual_seed(self.seed)
        self.sample_gen = torch.Generator(device=self.device).manual_seed(self.seed + 1)
        self.np_rng = np.random.default_rng([self.seed, 0xD0])
        if observation == "position":
            self.q = QNets(self.n_nets, D, c.hidden, self.torch_gen, self.world.n_actions).to(self.device)
        else:
            centred = observation == "map_centred"
            self.q = MapQNets(self.n_nets, map_shape(W, H, centred), D, c.hidden, self.torch_gen,
                              centred, self.world.n_actions).to(self.device)
        self.q_target = _frozen_copy(self.q)
        params = list(self.q.parameters())
        self.mixer = self.mixer_target = None
        if mixer is not None:
            self.mixer = mixer.build(c, N, S, self.torch_gen).to(self.device)
            self.mixer_target = _frozen_copy(self.mixer)
            params += self.mixer.parameters()
        # the rollouts compute the global states only for a mixer that reads them
        self.with_state = self.mixer is not None and self.mixer.needs_state
        # fused Adam: one kernel for all parameters (3x faster than the foreach version at this size); torch's
        # update without torch.optim.Optimizer, whose first step imports TorchDynamo (agents/adam.py)
        self.optimizer = Adam(params, lr=c.lr_start, fused=True)
        # one row per (environment, time step), all UAVs together: each UAV's own reward, or with a
        # mixer the one team reward its Q_tot is trained on (and the states it reads)
        f32 = torch.float32
        fields = {"obs": ((N, D), f32), "act": ((N,), torch.int64), "rew": ((N,) if mixer is None else (), f32),
                  "next_obs": ((N, D), f32), "done": ((), f32)}
        if self.with_state:
            fields.update(state=((S,), f32), next_state=((S,), f32))
        self.memory = ReplayMemory(c.replay_size, fields, self.device)

    # ---------------------------------------------------------------------------------------------
    # acting (decentralised: each UAV's argmax of its own Q-values on its own observation)

    def greedy(self, obs_np: np.ndarray) -> np.ndarray:
        """obs [B, N, D] -> each UAV's greedy action [B, N]."""
        q = self.q
        with torch.no_grad():
            obs = torch.from_numpy(obs_np).to(self.device)
            a = q(q.inputs(obs)).argmax(-1)  # [G, B*N or B]
            a = q.per_uav(a, obs_np.shape[1])
        return a.cpu().numpy()

    def policy(self, world: World) -> np.ndarray:
        """Greedy actions [B, N] in `world` (a `rollout` policy)."""
        if world.n_uavs != self.n_uavs:
            raise ValueError(f"the world has {world.n_uavs} UAVs, the learner {self.n_uavs}")
        return self.greedy(world.observations(self.observe_others, self.view))

    def q_values(self, obs, uav: int) -> np.ndarray:
        """Q-values [..., A] of UAV `uav`'s network for observations [..., D] (normalised as World.observations)."""
        q = self.q
        if self.view != "position":
            raise ValueError("q_values reads the paper's (x, y, t) observations; this learner reads maps: "
                             "call policy(world) instead")
        obs_dim = q.weights[0].shape[1]
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape[-1:] != (obs_dim,):
            raise ValueError(f"observations must end in dimension {obs_dim}, got shape {obs.shape}")
        if not 0 <= uav < self.n_uavs:
            raise ValueError(f"uav = {uav}: must be in 0..{self.n_uavs - 1}")
        g = 0 if q.n_nets == 1 else uav
        with torch.no_grad():
            x = torch.from_numpy(obs.reshape(1, -1, obs_dim)).to(self.device)
            w, b = q.weights, q.biases
            h = torch.baddbmm(b[0][g:g + 1], x, w[0][g:g + 1]).relu()
            h = torch.baddbmm(b[1][g:g + 1], h, w[1][g:g + 1]).relu()
            out = torch.baddbmm(b[2][g:g + 1], h, w[2][g:g + 1])
        return out.cpu().numpy().reshape(obs.shape[:-1] + (self.world.n_actions,))

    # ---------------------------------------------------------------------------------------------
    # learning

    def step(self, loss: torch.Tensor) -> None:
        """One Adam step down `loss`, then every `target_every` steps the hard copy into the target
        networks (Mnih et al., 2015; the mixer's with the Q-nets', so both targets are the same step's)."""
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.grad_steps += 1
        if self.grad_steps % self.cfg.target_every == 0:
            self.q_target.load_state_dict(self.q.state_dict())
            if self.mixer is not None:
                self.mixer_target.load_state_dict(self.mixer.state_dict())

    def rollouts(self, n_episodes: int, store, learn, should_stop=None) -> dict[str, np.ndarray]:
        """Train for the next `n_episodes` (rounded up to a multiple of n_envs); one value per episode.

        The loop of every Q-learner here: B = n_envs episodes in lockstep, each UAV epsilon-greedy on its
        own Q-values (environment b with its own episode's epsilon), the step size set once per rollout,
        `learn()` called `gradient_steps` times every `train_every` batched steps once the memory holds
        `learning_starts` transitions. What a transition is and how a step learns is the learner's:
        `store(obs, act, out, next_obs, done, state, next_state)` puts one batched step into the memory
        and returns the rewards it learns from, [B, k] (the N UAVs' own, or k = 1 team reward); the
        global states before and after the step (`World.global_state`) are given when the mixer needs
        them (`with_state`), else None; `learn()` takes one gradient step and returns its loss.

        Advances the episode and env_steps counters. Metrics: mean_sum_rate (mean over the T steps of the
        sampled sum rate of the served links), return (mean over the k columns of the undiscounted
        return of the stored rewards), safety, bumps, collisions (summed over UAVs), epsilon, step_size
        (the Adam step size of that rollout) and loss (mean loss of the gradient steps taken during that
        rollout; NaN before learning starts).

        `should_stop` (a callable, optional) is asked before every batched step, so a stop request is seen
        within one step however large n_envs is; if it returns true, `TrainingInterrupted` is raised and
        the learner must not be saved (reload the last checkpoint). Asking changes nothing in the numbers.
        """
        c = self.cfg
        n_episodes = check_int("n_episodes", n_episodes, 0, 10**9)
        B, N, T = c.n_envs, self.n_uavs, self.scenario.flight_time
        n_rollouts = -(-n_episodes // B)
        logs = {k: np.zeros(n_rollouts * B) for k in METRICS}
        world, with_state = self.world, self.with_state
        for r in range(n_rollouts):
            e0 = self.episode
            eps = epsilon_schedule(np.arange(e0, e0 + B), c.episodes, c.epsilon_decay)  # [B]
            lr = step_size_schedule(e0, c.episodes, c.lr_start, c.lr_end, c.lr_decay)
            for group in self.optimizer.param_groups:
                group["lr"] = lr
            self.world_seeded = start_rollout(world, self.pool, self.seed, self.world_seeded)
            sum_rate = np.zeros(B)
            ret = 0.0
            safety = np.zeros(B)
            bumps = np.zeros(B)
            coll = np.zeros(B)
            losses = []
            obs = world.observations(self.observe_others, self.view)
            state = world.global_state() if with_state else None
            for t in range(T):
                if should_stop is not None and should_stop():
                    raise TrainingInterrupted(f"stopped inside the rollout of episodes {e0}..{e0 + B - 1}")
                # epsilon-greedy: environment b explores with its own episode's epsilon
                act = self.greedy(obs)
                explore = self.np_rng.random((B, N)) < eps[:, None]
                act = np.where(explore, self.np_rng.integers(0, world.n_actions, size=(B, N)), act)
                out = world.step(act)
                next_obs = world.observations(self.observe_others, self.view)
                next_state = world.global_state() if with_state else None
                ret = ret + store(obs, act, out, next_obs, t == T - 1, state, next_state)
                obs, state = next_obs, next_state
                sum_rate += out.link_rate.sum(axis=(1, 2))
                safety += out.safety.sum(axis=1)
                bumps += out.bump.sum(axis=1)
                coll += out.collide.sum(axis=1)
                self.env_steps += 1
                if len(self.memory) >= max(c.learning_starts, 1) and self.env_steps % c.train_every == 0:
                    for _ in range(c.gradient_steps):
                        losses.append(learn())
            s = slice(r * B, (r + 1) * B)
            logs["mean_sum_rate"][s] = sum_rate / T
            logs["return"][s] = ret.mean(axis=1)
            logs["safety"][s] = safety
            logs["bumps"][s] = bumps
            logs["collisions"][s] = coll
            logs["epsilon"][s] = eps
            logs["step_size"][s] = lr
            logs["loss"][s] = np.mean(losses) if losses else np.nan
            self.episode += B
        return logs

    # ---------------------------------------------------------------------------------------------
    # checkpoints

    def signature(self) -> dict:
        """What a checkpoint must match to be loaded: the world, the hyperparameters, the modes and the
        networks' shapes (a learner adds what else tells it apart)."""
        return {
            "scenario": self.scenario.to_dict(),
            "cfg": asdict(self.cfg),
            "association": self.association,
            "reward_sharing": self.reward_sharing,
            "observe_others": self.observe_others,
            "n_nets": self.n_nets,
            "obs_dim": self.obs_dim,
            **map_signature(self.view, self.pool),
        }

    def state_dict(self) -> dict:
        """The counters, networks, optimizer, replay memory and every RNG: what a resumed run needs to
        continue exactly like an uninterrupted one (the learner puts its signature in front)."""
        st = self.world.state
        d = {
            "episode": self.episode,
            "grad_steps": self.grad_steps,
            "env_steps": self.env_steps,
            "q": self.q.state_dict(),
            "q_target": self.q_target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "memory": self.memory.state_dict(),
            "torch_gen": self.torch_gen.get_state(),
            "sample_gen": self.sample_gen.get_state(),
            "np_rng": self.np_rng.bit_generator.state,
            "world": {"rng": torch.from_numpy(st.rng.view(np.int64).copy()), "seeded": self.world_seeded},
        }
        if self.pool is not None:
            d["pool"] = self.pool.state_dict()
        if self.mixer is not None:
            d.update(mixer=self.mixer.state_dict(), mixer_target=self.mixer_target.state_dict())
        return d

    def load_state_dict(self, d: dict, signature: dict, what: str) -> None:
        """Check `d`'s signature against `signature` (the learner's), then restore `state_dict`."""
        if not isinstance(d, dict) or "signature" not in d:
            raise ValueError(f"not a {what} checkpoint (no 'signature' entry)")
        theirs = d["signature"]
        diff = checkpoint.signature_diff(signature, theirs)
        if diff:
            raise ValueError(f"checkpoint does not match this learner: {', '.join(diff)} differ "
                             f"(build the learner with the checkpoint's scenario and settings)")
        self.episode = int(d["episode"])
        self.grad_steps = int(d["grad_steps"])
        self.env_steps = int(d["env_steps"])
        self.q.load_state_dict(d["q"])
        self.q_target.load_state_dict(d["q_target"])
        self.optimizer.load_state_dict(d["optimizer"])
        self.memory.load_state_dict(d["memory"])
        self.torch_gen.set_state(d["torch_gen"])
        self.sample_gen.set_state(d["sample_gen"])
        self.np_rng.bit_generator.state = d["np_rng"]
        # the fading streams continue where the checkpoint left them
        self.world.set_rng_state(d["world"]["rng"].numpy().view(np.uint64))
        self.world_seeded = bool(d["world"]["seeded"])
        if self.pool is not None:
            self.pool.load_state_dict(d["pool"], self.world)
        if self.mixer is not None:
            self.mixer.load_state_dict(d["mixer"])
            self.mixer_target.load_state_dict(d["mixer_target"])


def _frozen_copy(module: torch.nn.Module) -> torch.nn.Module:
    """A target network: a copy that no gradient reaches (it changes only at the hard copies)."""
    target = copy.deepcopy(module)
    target.requires_grad_(False)
    return target


# --------------------------------------------------------------------------------------------------
# The learner
# --------------------------------------------------------------------------------------------------


class DQNLearner:
    """Independent DQN learners for the N UAVs of `scenario` (one network each, or one shared).

    Args:
        scenario: the `Scenario` to learn on (its `fading` flag decides whether training rewards are
            sampled or expected).
        cfg: the hyperparameters.
        association, reward_sharing: the world's modes (see `World`).
        observe_others: append the other UAVs' (x, y) to each UAV's observation.
        seed: seeds the weights, the exploration, the replay sampling and the fading streams.
        device: "cpu", "cuda" or "auto" (cuda if available).
        observation: "position" (the paper's (x, y, t)), "map" or "map_centred" (the Q-nets read the map through
            `encoder.MapEncoder`).
        pool: an `envs.pool.MapPool`: fly its maps, a map per environment drawn at each rollout (else `scenario`).

    The networks, memory, generators and counters are in `self.core` (a `QCore`); this class is the
    independent learners' TD target and update, and what they store of a step.
    """

    def __init__(self, scenario, cfg: DQNConfig | None = None, association: str = "max_snr",
                 reward_sharing: str = "team", observe_others: bool = False, seed: int = 0,
                 device: str = "cpu", observation: str = "position", pool=None):
        cfg = DQNConfig() if cfg is None else cfg
        self.cfg = from_table(DQNConfig, to_table(cfg), "dqn")  # validates every field, errors name [dqn]
        # each UAV learns from the reward the world gives it (own or team): no mixer
        self.core = QCore(scenario, self.cfg, association, reward_sharing, reward_sharing, observe_others, seed, device,
                          observation=observation, pool=pool)

    # the trainer, the evaluator and the benchmarks read these of any Q-learner
    episode = property(lambda self: self.core.episode, doc="episodes trained so far")
    grad_steps = property(lambda self: self.core.grad_steps, doc="gradient steps taken so far")
    sample_gen = property(lambda self: self.core.sample_gen, doc="the replay-sampling generator (on the device)")

    # ---------------------------------------------------------------------------------------------
    # acting

    def policy(self, world: World) -> np.ndarray:
        """Greedy actions [B, N] for the current state of `world` (a `rollout` policy)."""
        return self.core.policy(world)

    def q_values(self, obs: np.ndarray, uav: int = 0) -> np.ndarray:
        """Q-values [..., 4] of UAV `uav` for observations [..., D] (normalised as World.observations)."""
        return self.core.q_values(obs, uav)

    # ---------------------------------------------------------------------------------------------
    # learning

    def td_target(self, rew, next_obs, done) -> torch.Tensor:
        """r + gamma * (1 - done) * Q_target(s', a*) per network: [G, M] (M = batch, x N if shared).

        a* = argmax of the target network (DQN), or of the online network (Double DQN).
        """
        q, q_target, inputs = self.core.q, self.core.q_target, self.core.q.inputs
        with torch.no_grad():
            x = inputs(next_obs)
            q_next = q_target(x)
            if self.cfg.double_dqn:
                a_star = q(x).argmax(-1, keepdim=True)
                v_next = q_next.gather(-1, a_star).squeeze(-1)
            else:
                v_next = q_next.max(-1).values
            r = inputs(rew.unsqueeze(-1)).squeeze(-1)
            not_done = (1.0 - done).unsqueeze(-1).expand(-1, self.core.n_uavs)
            not_done = inputs(not_done.unsqueeze(-1)).squeeze(-1)
            return r + self.cfg.gamma * not_done * v_next

    def gradient_step(self, obs, act, rew, next_obs, done) -> float:
        """One Adam step on a minibatch: obs/next_obs [M, N, D], act/rew [M, N], done [M]."""
        q = self.core.q
        y = self.td_target(rew, next_obs, done)
        q_a = q(q.inputs(obs)).gather(-1, q.inputs(act.unsqueeze(-1))).squeeze(-1)  # [G, M]
        if self.cfg.loss == "huber":
            per = torch.nn.functional.smooth_l1_loss(q_a, y, reduction="none")
        else:
            per = torch.nn.functional.mse_loss(q_a, y, reduction="none")
        # mean over the minibatch, summed over the networks: each network gets the gradient of its
        # own mean loss (independent learners), whatever the number of networks
        loss_per_net = per.mean(-1)
        self.core.step(loss_per_net.sum())
        return float(loss_per_net.detach().mean())

    def _store(self, obs, act, out, next_obs, done: bool, state=None, next_state=None) -> np.ndarray:
        self.core.memory.add(obs=obs, act=act, rew=out.reward, next_obs=next_obs, done=done)
        return out.reward

    def _learn(self) -> float:
        m = self.core.memory.sample(self.cfg.batch_size, self.core.sample_gen)
        return self.gradient_step(m["obs"], m["act"], m["rew"], m["next_obs"], m["done"])

    def train(self, n_episodes: int, should_stop=None) -> dict[str, np.ndarray]:
        """Train the next `n_episodes` (rounded up to a multiple of n_envs). One value per episode of
        each of `METRICS` (see `QCore.rollouts`); return is the mean over UAVs of their own returns.
        `should_stop`: see `QCore.rollouts`."""
        return self.core.rollouts(n_episodes, self._store, self._learn, should_stop=should_stop)

    # ---------------------------------------------------------------------------------------------
    # checkpoints

    def state_dict(self) -> dict:
        """Everything a resumed run needs to continue exactly like an uninterrupted one."""
        return {"signature": self.core.signature(), **self.core.state_dict()}

    def load_state_dict(self, d: dict) -> None:
        """Restore a `state_dict`; refuses one of another scenario, configuration or shape."""
        self.core.load_state_dict(d, self.core.signature(), "DQNLearner")
