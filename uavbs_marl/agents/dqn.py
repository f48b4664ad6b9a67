"""Independent DQN, the paper's Q-net (Sections IV-B and V-B), in torch.

One learner, read top to bottom:

1. `DQNConfig`: every hyperparameter, with its check and the reason for its value.
2. `QNets`: G multilayer perceptrons (x, y, t [, others' x, y]) -> 100 -> 100 -> 4 Q-values, stored as
   stacked weight tensors and evaluated with batched matrix products, so the N independent learners
   of N UAVs cost one forward pass (G = N; G = 1 with `share_parameters`).
3. `DQNLearner`: collects experience from `n_envs` environments of the batched `World` in lockstep
   with epsilon-greedy actions, stores it in a replay memory, and takes gradient steps on the TD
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
from dataclasses import asdict, dataclass

import numpy as np
import torch

from ..config import boolean, float_in, int_in, one_of, param
from ..envs.world import World
from .schedules import epsilon as epsilon_schedule
from .schedules import step_size as step_size_schedule


@dataclass
class DQNConfig:
    episodes: int = param(27_000, int_in(1, 10**9), "training episodes (paper: 27,000); the length the schedules decay over")
    hidden: int = param(100, int_in(1, 4096), "neurons in each of the two hidden layers (paper: 100)")
    gamma: float = param(0.99, float_in(0.0, 1.0), "discount factor (paper: 0.99)")
    epsilon_decay: float = param(14.0, float_in(0.0, 1000.0), "lambda of epsilon = exp(-lambda * episode / episodes) (paper: 14)")
    lr_start: float = param(0.005, float_in(0.0, 1.0, lo_open=True), "Adam step size at the first episode (paper: 0.005)")
    lr_end: float = param(0.00005, float_in(0.0, 1.0, lo_open=True), "Adam step size at the last episode (paper: 0.00005)")
    lr_decay: float = param(5.0, float_in(0.0, 1000.0), "lambda of the exponential step-size decay (paper: 5)")
    n_envs: int = param(
        20, int_in(1, 65536),
        "episodes collected in parallel on the batched world; train(n) runs n rounded up to a multiple of "
        "this. 20 divides 27,000 and gives 67,500 batched steps (= gradient steps) in 27,000 episodes: "
        "about 90 s on one core, 99.2-99.6 % of the optimum (seeds 0-2). 40 halves the time (50 s) and "
        "also ends at 99.6 %, but dipped to 95.5 % of the optimum mid-run (fewer updates per episode)")
    replay_size: int = param(
        50_000, int_in(1, 10**8),
        "replay memory in transitions (one per environment and step); 50,000 = the last 1,000 episodes "
        "of T = 50: old enough to decorrelate the minibatches, recent enough to follow the improving "
        "policy. Scale it with T (the city30 configs: 116,000 for T = 116); unscaled, 27,000 episodes on "
        "city30_n1 ended at 90.8-98.0 % of the optimum, scaled at 98.6-99.0 % (3 seeds)")
    batch_size: int = param(
        128, int_in(1, 65536),
        "transitions per gradient step (per network); the cost of a step is nearly proportional to it "
        "at this size (the 100 x 100 matrix products dominate)")
    learning_starts: int = param(
        1_000, int_in(0, 10**8),
        "transitions in memory before the first gradient step (50 batched steps of 20 envs: the first "
        "rollout fills it with random flights so the first minibatches are not all from t = 0)")
    train_every: int = param(1, int_in(1, 10**6), "batched env steps between gradient updates (1: one update per batched step)")
    gradient_steps: int = param(1, int_in(1, 10**6), "gradient steps at each update (with n_envs = 20: one step per 20 new transitions)")
    target_every: int = param(
        500, int_in(1, 10**8),
        "gradient steps between copies into the target network (Mnih et al. 2015's hard update); 500 "
        "steps = 200 episodes of T = 50 at n_envs = 20, 135 copies in 27,000 episodes. Scale it with T, "
        "as replay_size (the city30 configs: 1,160)")
    double_dqn: bool = param(
        False, boolean(),
        "Double DQN target (van Hasselt et al., 2016): the online network picks the next action, the "
        "target network values it. Off: plain DQN already reaches > 99 % of the optimum here")
    loss: str = param(
        "huber", one_of("huber", "mse"),
        "TD loss: huber (smooth L1 with delta 1, Mnih et al.'s error clipping: a large TD error early in "
        "training, when Q-values of ~55 are far off, cannot blow up a step) or mse")
    share_parameters: bool = param(False, boolean(), "one network for all UAVs (else one per UAV, each learning from its own reward)")
    torch_threads: int = param(
        1, int_in(0, 1024),
        "torch.set_num_threads at construction (process-wide; 0: leave as is). Measured on 2 cores, "
        "27,000 episodes: 1 thread 85-94 s; 2 threads 77 s on an idle machine but 356 s while another "
        "process held the second core (every small op waits for both threads). The thread count must "
        "stay fixed for bit-identical runs")


# --------------------------------------------------------------------------------------------------
# The networks
# --------------------------------------------------------------------------------------------------


class QNets(torch.nn.Module):
    """G independent MLPs D -> hidden -> hidden -> 4 (ReLU), evaluated together.

    forward(x [G, M, D]) -> [G, M, 4]. Weights are stacked [G, fan_in, fan_out]; each network is
    initialised like torch.nn.Linear (uniform in +-1/sqrt(fan_in) for weights and biases).
    """

    def __init__(self, n_nets: int, n_in: int, hidden: int, generator: torch.Generator):
        super().__init__()
        sizes = [(n_in, hidden), (hidden, hidden), (hidden, 4)]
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


class TrainingInterrupted(Exception):
    """`train`'s should_stop fired inside a rollout: the learner is mid-rollout (replay memory, networks
    and generators moved on, the episode counter not), so its state must be discarded and the last
    checkpoint loaded instead."""


def resolve_device(device: str) -> torch.device:
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device not in ("cpu", "cuda"):
        raise ValueError(f"device = {device!r}: must be 'cpu', 'cuda' or 'auto'")
    if device == "cuda" and not torch.cuda.is_available():
        raise ValueError("device = 'cuda': no CUDA device is available (use 'cpu' or 'auto')")
    return torch.device(device)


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
    """

    def __init__(self, scenario, cfg: DQNConfig | None = None, association: str = "max_snr",
                 reward_sharing: str = "team", observe_others: bool = False, seed: int = 0,
                 device: str = "cpu"):
        from ..config import from_table, to_table
        from ..validation import check_bool, check_int

        cfg = DQNConfig() if cfg is None else cfg
        self.cfg = from_table(DQNConfig, to_table(cfg), "dqn")  # validates every field
        self.scenario = scenario
        self.association = association
        self.reward_sharing = reward_sharing
        self.observe_others = check_bool("observe_others", observe_others)
        self.seed = check_int("seed", seed, 0, 2**63 - 1)
        self.device = resolve_device(device)
        if self.cfg.torch_threads:
            torch.set_num_threads(self.cfg.torch_threads)

        c = self.cfg
        self.world = World(scenario, c.n_envs, association, reward_sharing)
        self.n_uavs = N = scenario.n_uavs
        self.obs_dim = D = 3 + (2 * (N - 1) if observe_others and N > 1 else 0)
        self.n_nets = 1 if c.share_parameters else N
        self.episode = 0

        # generators: torch for the weights and the replay sampling, numpy for exploration
        self.torch_gen = torch.Generator(device="cpu").manual_seed(self.seed)
        self.sample_gen = torch.Generator(device=self.device).manual_seed(self.seed + 1)
        self.np_rng = np.random.default_rng([self.seed, 0xD0])
        self.q = QNets(self.n_nets, D, c.hidden, self.torch_gen).to(self.device)
        self.q_target = copy.deepcopy(self.q)
        self.q_target.requires_grad_(False)
        # fused Adam: one kernel for all parameters (3x faster than the foreach version at this size)
        self.optimizer = torch.optim.Adam(self.q.parameters(), lr=c.lr_start, fused=True)
        self.grad_steps = 0
        self.env_steps = 0  # batched env steps taken (drives train_every)

        # replay memory: one row per (environment, time step), all UAVs together
        cap = c.replay_size
        dev = self.device
        self.mem_obs = torch.zeros((cap, N, D), device=dev)
        self.mem_next = torch.zeros((cap, N, D), device=dev)
        self.mem_act = torch.zeros((cap, N), dtype=torch.int64, device=dev)
        self.mem_rew = torch.zeros((cap, N), device=dev)
        self.mem_done = torch.zeros(cap, device=dev)
        self.mem_ptr = 0
        self.mem_size = 0
        self._world_seeded = False

    # ---------------------------------------------------------------------------------------------
    # acting

    def _net_input(self, obs: torch.Tensor) -> torch.Tensor:
        """[M, N, D] observations of all UAVs -> [G, M', D] input of the stacked networks."""
        if self.n_nets == 1:
            return obs.reshape(1, -1, obs.shape[-1])  # shared: all UAVs' rows through one net
        return obs.transpose(0, 1)

    def _greedy(self, obs_np: np.ndarray) -> np.ndarray:
        """obs [B, N, D] -> greedy actions [B, N]."""
        B = obs_np.shape[0]
        with torch.no_grad():
            obs = torch.from_numpy(obs_np).to(self.device)
            q = self.q(self._net_input(obs))  # [G, B*N or B, 4]
            a = q.argmax(-1)
            a = a.reshape(B, self.n_uavs) if self.n_nets == 1 else a.transpose(0, 1)
        return a.cpu().numpy()

    def policy(self, world: World) -> np.ndarray:
        """Greedy actions [B, N] for the current state of `world` (a `rollout` policy)."""
        if world.n_uavs != self.n_uavs:
            raise ValueError(f"the world has {world.n_uavs} UAVs, the learner {self.n_uavs}")
        return self._greedy(world.observations(self.observe_others))

    def q_values(self, obs: np.ndarray, uav: int = 0) -> np.ndarray:
        """Q-values [..., 4] of UAV `uav` for observations [..., D] (normalised as World.observations)."""
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape[-1:] != (self.obs_dim,):
            raise ValueError(f"observations must end in dimension {self.obs_dim}, got shape {obs.shape}")
        if not 0 <= uav < self.n_uavs:
            raise ValueError(f"uav = {uav}: must be in 0..{self.n_uavs - 1}")
        g = 0 if self.n_nets == 1 else uav
        with torch.no_grad():
            x = torch.from_numpy(obs.reshape(1, -1, self.obs_dim)).to(self.device)
            w, b = self.q.weights, self.q.biases
            h = torch.baddbmm(b[0][g:g + 1], x, w[0][g:g + 1]).relu()
            h = torch.baddbmm(b[1][g:g + 1], h, w[1][g:g + 1]).relu()
            q = torch.baddbmm(b[2][g:g + 1], h, w[2][g:g + 1])
        return q.cpu().numpy().reshape(obs.shape[:-1] + (4,))

    # ---------------------------------------------------------------------------------------------
    # learning

    def td_target(self, rew, next_obs, done) -> torch.Tensor:
        """r + gamma * (1 - done) * Q_target(s', a*) per network: [G, M] (M = batch, x N if shared).

        a* = argmax of the target network (DQN), or of the online network (Double DQN).
        """
        with torch.no_grad():
            x = self._net_input(next_obs)
            q_next = self.q_target(x)
            if self.cfg.double_dqn:
                a_star = self.q(x).argmax(-1, keepdim=True)
                v_next = q_next.gather(-1, a_star).squeeze(-1)
            else:
                v_next = q_next.max(-1).values
            r = self._net_input(rew.unsqueeze(-1)).squeeze(-1)
            not_done = (1.0 - done).unsqueeze(-1).expand(-1, self.n_uavs)
            not_done = self._net_input(not_done.unsqueeze(-1)).squeeze(-1)
            return r + self.cfg.gamma * not_done * v_next

    def gradient_step(self, obs, act, rew, next_obs, done) -> float:
        """One Adam step on a minibatch: obs/next_obs [M, N, D], act/rew [M, N], done [M]."""
        y = self.td_target(rew, next_obs, done)
        q = self.q(self._net_input(obs))
        a = self._net_input(act.unsqueeze(-1))
        q_a = q.gather(-1, a).squeeze(-1)  # [G, M]
        if self.cfg.loss == "huber":
            per = torch.nn.functional.smooth_l1_loss(q_a, y, reduction="none")
        else:
            per = torch.nn.functional.mse_loss(q_a, y, reduction="none")
        # mean over the minibatch, summed over the networks: each network gets the gradient of its
        # own mean loss (independent learners), whatever the number of networks
        loss_per_net = per.mean(-1)
        self.optimizer.zero_grad(set_to_none=True)
        loss_per_net.sum().backward()
        self.optimizer.step()
        self.grad_steps += 1
        if self.grad_steps % self.cfg.target_every == 0:
            self.q_target.load_state_dict(self.q.state_dict())
        return float(loss_per_net.detach().mean())

    def _store(self, obs, act, rew, next_obs, done: bool) -> None:
        B = obs.shape[0]
        cap = self.cfg.replay_size
        dev = self.device
        idx = (self.mem_ptr + torch.arange(B, device=dev)) % cap
        self.mem_obs[idx] = torch.from_numpy(obs).to(dev)
        self.mem_next[idx] = torch.from_numpy(next_obs).to(dev)
        self.mem_act[idx] = torch.from_numpy(act).to(dev)
        self.mem_rew[idx] = torch.from_numpy(rew.astype(np.float32)).to(dev)
        self.mem_done[idx] = float(done)
        self.mem_ptr = (self.mem_ptr + B) % cap
        self.mem_size = min(self.mem_size + B, cap)

    def _sample(self):
        idx = torch.randint(self.mem_size, (self.cfg.batch_size,), device=self.device, generator=self.sample_gen)
        return self.mem_obs[idx], self.mem_act[idx], self.mem_rew[idx], self.mem_next[idx], self.mem_done[idx]

    def train(self, n_episodes: int, should_stop=None) -> dict[str, np.ndarray]:
        """Train the next `n_episodes` (rounded up to a multiple of n_envs). One value per episode:

        mean_sum_rate (mean over the T steps of the sampled sum rate of the served links), return (mean
        over UAVs of the undiscounted return), safety, bumps, collisions (summed over UAVs), epsilon,
        step_size (the Adam step size of that rollout) and loss (mean loss of the gradient steps taken
        during that rollout; NaN before learning starts).

        `should_stop` (a callable, optional) is asked before every batched step, so a stop request is
        seen within one step however large n_envs is; if it returns true, `TrainingInterrupted` is
        raised and this learner must not be saved (reload the last checkpoint). Asking changes nothing
        in the numbers.
        """
        from ..validation import check_int

        c = self.cfg
        n_episodes = check_int("n_episodes", n_episodes, 0, 10**9)
        B, N, T = c.n_envs, self.n_uavs, self.scenario.flight_time
        n_rollouts = -(-n_episodes // B)
        keys = ("mean_sum_rate", "return", "safety", "bumps", "collisions", "epsilon", "step_size", "loss")
        logs = {k: np.zeros(n_rollouts * B) for k in keys}
        world = self.world
        for r in range(n_rollouts):
            e0 = self.episode
            eps = epsilon_schedule(np.arange(e0, e0 + B), c.episodes, c.epsilon_decay)  # [B]
            lr = step_size_schedule(e0, c.episodes, c.lr_start, c.lr_end, c.lr_decay)
            for group in self.optimizer.param_groups:
                group["lr"] = lr
            if self._world_seeded:
                world.reset()  # the fading streams continue
            else:
                world.reset(seed=self.seed)
                self._world_seeded = True
            sum_rate = np.zeros(B)
            ret = np.zeros((B, N))
            safety = np.zeros(B)
            bumps = np.zeros(B)
            coll = np.zeros(B)
            losses = []
            obs = world.observations(self.observe_others)
            for t in range(T):
                if should_stop is not None and should_stop():
                    raise TrainingInterrupted(f"stopped inside the rollout of episodes {e0}..{e0 + B - 1}")
                # epsilon-greedy: environment b explores with its own episode's epsilon
                act = self._greedy(obs)
                explore = self.np_rng.random((B, N)) < eps[:, None]
                act = np.where(explore, self.np_rng.integers(0, 4, size=(B, N)), act)
                out = world.step(act)
                next_obs = world.observations(self.observe_others)
                self._store(obs, act, out.reward, next_obs, done=(t == T - 1))
                obs = next_obs
                sum_rate += out.link_rate.sum(axis=(1, 2))
                ret += out.reward
                safety += out.safety.sum(axis=1)
                bumps += out.bump.sum(axis=1)
                coll += out.collide.sum(axis=1)
                self.env_steps += 1
                if self.mem_size >= max(c.learning_starts, 1) and self.env_steps % c.train_every == 0:
                    for _ in range(c.gradient_steps):
                        losses.append(self.gradient_step(*self._sample()))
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

    def _signature(self) -> dict:
        return {
            "scenario": self.scenario.to_dict(),
            "cfg": asdict(self.cfg),
            "association": self.association,
            "reward_sharing": self.reward_sharing,
            "observe_others": self.observe_others,
            "n_nets": self.n_nets,
            "obs_dim": self.obs_dim,
        }

    def state_dict(self) -> dict:
        """Everything a resumed run needs to continue exactly like an uninterrupted one."""
        st = self.world.state
        return {
            "signature": self._signature(),
            "episode": self.episode,
            "grad_steps": self.grad_steps,
            "env_steps": self.env_steps,
            "q": self.q.state_dict(),
            "q_target": self.q_target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "memory": {
                "obs": self.mem_obs[: self.mem_size].cpu().clone(),
                "next_obs": self.mem_next[: self.mem_size].cpu().clone(),
                "act": self.mem_act[: self.mem_size].cpu().clone(),
                "rew": self.mem_rew[: self.mem_size].cpu().clone(),
                "done": self.mem_done[: self.mem_size].cpu().clone(),
                "ptr": self.mem_ptr,
                "size": self.mem_size,
            },
            "torch_gen": self.torch_gen.get_state(),
            "sample_gen": self.sample_gen.get_state(),
            "np_rng": self.np_rng.bit_generator.state,
            "world": {"rng": torch.from_numpy(st.rng.view(np.int64).copy()), "seeded": self._world_seeded},
        }

    def load_state_dict(self, d: dict) -> None:
        """Restore a `state_dict`; refuses one of another scenario, configuration or shape."""
        if not isinstance(d, dict) or "signature" not in d:
            raise ValueError("not a DQNLearner checkpoint (no 'signature' entry)")
        mine, theirs = self._signature(), d["signature"]
        diff = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
        if diff:
            raise ValueError(f"checkpoint does not match this learner: {', '.join(diff)} differ "
                             f"(build the learner with the checkpoint's scenario and settings)")
        self.episode = int(d["episode"])
        self.grad_steps = int(d["grad_steps"])
        self.env_steps = int(d["env_steps"])
        self.q.load_state_dict(d["q"])
        self.q_target.load_state_dict(d["q_target"])
        self.optimizer.load_state_dict(d["optimizer"])
        m = d["memory"]
        n = int(m["size"])
        self.mem_obs[:n] = m["obs"].to(self.device)
        self.mem_next[:n] = m["next_obs"].to(self.device)
        self.mem_act[:n] = m["act"].to(self.device)
        self.mem_rew[:n] = m["rew"].to(self.device)
        self.mem_done[:n] = m["done"].to(self.device)
        self.mem_ptr, self.mem_size = int(m["ptr"]), n
        self.torch_gen.set_state(d["torch_gen"])
        self.sample_gen.set_state(d["sample_gen"])
        self.np_rng.bit_generator.state = d["np_rng"]
        # the fading streams continue where the checkpoint left them
        self.world.set_rng_state(d["world"]["rng"].numpy().view(np.uint64))
        self._world_seeded = bool(d["world"]["seeded"])
