"""PPO for the N UAVs on the batched world: IPPO (each UAV's critic sees its own observation) and MAPPO
(the critic sees the global state, Yu et al. 2022, "The Surprising Effectiveness of PPO in Cooperative
Multi-Agent Games").

One learner class, read top to bottom:

1. **Rollouts.** B = n_envs whole episodes in lockstep on the compiled `World`; each UAV samples its
   move from its actor on its own observation (decentralised execution), the world's action masks applied
   to the logits, so a move that would hit the boundary or be overridden by the safety controller has
   probability 0 (Gumbel-max sampling with the masked logits at -inf: a masked move is never drawn).
2. **Advantages.** GAE(lambda) over each episode (Schulman et al. 2016). An episode ends at T, so no value
   is bootstrapped past it.
3. **Update.** `epochs` passes over the rollout in `minibatches` shuffled minibatches: the clipped
   surrogate (Schulman et al. 2017), the clipped value loss on normalised values (value normalisation
   by the running mean and variance of the returns, as MAPPO's ValueNorm), an entropy bonus whose
   coefficient falls linearly over training, gradient-norm clipping, Adam with a linearly annealed step.
   A minibatch's rows are gathered once, and its gradient is summed over chunks of `update_chunk` rows, so
   that a chunk's activations stay in the CPU's caches.

Actors and critics: one network each shared by all UAVs, with a one-hot UAV id appended to its input
(the default: MAPPO's parameter sharing), or one network per UAV (`share_parameters = false`). IPPO's
critic reads what the actor reads; MAPPO's reads `World.global_state` (every UAV's position and t), plus
the id, or (`critic_heads`) the state alone, once per environment, with one output per UAV: the same values
from N times fewer rows, an update's minibatches then drawn as whole env steps. The hidden layers are tanh
(computed as 2 sigmoid(2x) - 1: `fast_tanh`) or relu (`activation`). Rewards are the env's
(`env.reward_sharing`: team, own or difference); MAPPO's natural one is the team reward.

Metrics per episode (`METRICS`): mean_sum_rate, return (mean over UAVs of their undiscounted returns),
safety, bumps, collisions, epsilon (here the policy's exploration: the mean over steps and UAVs of one
minus the probability of its most likely move), step_size (Adam's, that rollout) and loss (the mean total
loss of the update after that rollout).
"""

from __future__ import annotations

from dataclasses import asdict

import numpy as np
import torch

from .. import checkpoint
from ..envs.pool import map_signature, pool_world, start_rollout
from ..envs.world import GLOBAL_MAP_CHANNELS, World, map_shape, observation_size
from ..validation import absent_values, check_bool, check_int, from_table, to_table
from .adam import Adam
from .allocator import keep_freed_memory
from .dqn import torch_setup
from .encoder import MapEncoder, map_network
from .hyperparams import IPPOConfig, MAPPOConfig, PPOConfig
from .learner import METRICS, TrainingInterrupted

# --------------------------------------------------------------------------------------------------
# networks: G independent two-layer MLPs evaluated as one batched matrix product

class SigmoidTanh(torch.autograd.Function):
    """tanh(z) computed as 2 sigmoid(2z) - 1: the same function to about 2e-7, three times faster on this CPU
    (torch's sigmoid is vectorised, its tanh about 3.3 ns an element: a quarter of an update). The backward is
    tanh's own, (1 - y^2) g, from the output."""

    @staticmethod
    def forward(ctx, z):
        y = torch.sigmoid(z * 2.0).mul_(2.0).sub_(1.0)
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx, grad):
        (y,) = ctx.saved_tensors
        return torch.ops.aten.tanh_backward(grad, y)


ACTIVATIONS = {"tanh": torch.tanh, "relu": torch.relu, "sigmoid_tanh": SigmoidTanh.apply}


class GroupMLP(torch.nn.Module):
    """G MLPs in -> hidden -> hidden -> out with `activation` (tanh or relu), on inputs [G, M, in] (one per
    UAV, or G = 1 shared). Orthogonal initialisation (gain sqrt 2, the output `out_gain`: 0.01 for the actor,
    so the first policy is near uniform; 1 for the critic), drawn from `generator`."""

    def __init__(self, n_groups: int, n_in: int, hidden: int, n_out: int, out_gain: float, generator,
                 activation: str = "tanh", fast_tanh: bool = False):
        super().__init__()
        self.act = ACTIVATIONS["sigmoid_tanh" if fast_tanh and activation == "tanh" else activation]
        dims = [(n_in, hidden), (hidden, hidden), (hidden, n_out)]
        gains = [2 ** 0.5, 2 ** 0.5, out_gain]
        self.weights = torch.nn.ParameterList()
        self.biases = torch.nn.ParameterList()
        for (a, b), gain in zip(dims, gains):
            w = torch.empty(n_groups, a, b)
            for g in range(n_groups):
                torch.nn.init.orthogonal_(w[g], gain=gain, generator=generator)
            self.weights.append(torch.nn.Parameter(w))
            self.biases.append(torch.nn.Parameter(torch.zeros(n_groups, 1, b)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        w, b = self.weights, self.biases
        h = self.act(torch.baddbmm(b[0], x, w[0]))
        h = self.act(torch.baddbmm(b[1], h, w[1]))
        return torch.baddbmm(b[2], h, w[2])


def masked_log_probs(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """log pi(a) with the masked moves at -inf (never NaN); a row with no allowed move is left unmasked
    (the world's safety controller decides that step's move anyway)."""
    mask = mask | ~mask.any(-1, keepdim=True)
    return torch.log_softmax(logits.masked_fill(~mask, float("-inf")), dim=-1)


def entropy_of(logp: torch.Tensor) -> torch.Tensor:
    """The entropy of each row of log-probabilities, 0 * log 0 taken as 0 for the masked moves."""
    p = logp.exp()
    # -inf replaced before the product: 0 * -inf would make the gradient NaN even where it is not selected
    return -(p * torch.where(p > 0, logp, torch.zeros_like(logp))).sum(-1)


def gae(rewards: torch.Tensor, values: torch.Tensor, gamma: float, lam: float) -> torch.Tensor:
    """GAE(lambda) advantages [T, ...] of one batch of episodes that all end after step T - 1 (no value
    bootstrapped past the end): A_t = delta_t + gamma lambda A_{t+1}, delta_t = r_t + gamma V_{t+1} - V_t."""
    T = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(rewards[0])
    for t in range(T - 1, -1, -1):
        next_value = values[t + 1] if t + 1 < T else torch.zeros_like(values[t])
        delta = rewards[t] + gamma * next_value - values[t]
        last = delta + gamma * lam * last
        adv[t] = last
    return adv


def clipped_surrogate(logp: torch.Tensor, old_logp: torch.Tensor, adv: torch.Tensor, clip: float) -> torch.Tensor:
    """PPO's policy loss: -mean(min(ratio A, clip(ratio, 1 - clip, 1 + clip) A))."""
    ratio = torch.exp(logp - old_logp)
    return -torch.min(ratio * adv, ratio.clamp(1.0 - clip, 1.0 + clip) * adv).mean()


def clipped_value_loss(value: torch.Tensor, old_value: torch.Tensor, target: torch.Tensor, clip: float) -> torch.Tensor:
    """0.5 mean(max((v - y)^2, (v_old + clip(v - v_old, -clip, clip) - y)^2)); clip 0: the plain squared error."""
    if clip <= 0:
        return 0.5 * ((value - target) ** 2).mean()
    clipped = old_value + (value - old_value).clamp(-clip, clip)
    return 0.5 * torch.max((value - target) ** 2, (clipped - target) ** 2).mean()


class ReturnNorm:
    """The running mean and variance of the returns (Chan et al.'s parallel update: exact over every return
    seen), by which the critic's targets are standardised."""

    def __init__(self):
        self.count, self.mean, self.m2 = 0.0, 0.0, 0.0

    @property
    def std(self) -> float:
        return max((self.m2 / self.count) ** 0.5, 1e-6) if self.count else 1.0

    def update(self, x: torch.Tensor) -> None:
        n, mean = float(x.numel()), float(x.mean())
        m2 = float(((x - mean) ** 2).sum())
        total = self.count + n
        delta = mean - self.mean
        self.mean += delta * n / total
        self.m2 += m2 + delta ** 2 * self.count * n / total
        self.count = total

    def state_dict(self) -> dict:
        return {"count": self.count, "mean": self.mean, "m2": self.m2}

    def load_state_dict(self, d: dict) -> None:
        self.count, self.mean, self.m2 = float(d["count"]), float(d["mean"]), float(d["m2"])


# --------------------------------------------------------------------------------------------------
# the learner


class PPOLearner:
    """IPPO or MAPPO (`centralised`) for the N UAVs of `scenario`.

    Args:
        scenario: the `Scenario` to learn on.
        cfg: `IPPOConfig` or `MAPPOConfig` (or `PPOConfig`).
        association, reward_sharing: the world's modes (`World`); each UAV learns from the reward the world
            gives it.
        observe_others: append the other UAVs' (x, y) to each UAV's observation.
        seed: seeds the weights, the sampling of moves, the minibatches and the fading streams.
        device: "cpu", "cuda" or "auto".
        centralised: the critic reads the global state (MAPPO) instead of the UAV's observation (IPPO).
        observation: "position" (the paper's (x, y, t)), "map" or "map_centred" (`World.observations`: actor and
            critic read the map through `encoder.MapEncoder`; MAPPO's critic reads `World.global_state`'s map).
        pool: an `envs.pool.MapPool`: fly its maps, a map per environment drawn at each rollout (else `scenario`).
    """

    def __init__(self, scenario, cfg: PPOConfig | None = None, association: str = "max_snr",
                 reward_sharing: str = "team", observe_others: bool = False, seed: int = 0, device: str = "cpu",
                 centralised: bool = False, observation: str = "position", pool=None):
        cls = type(cfg) if cfg is not None else (MAPPOConfig if centralised else IPPOConfig)
        section = "mappo" if centralised else "ippo"
        self.cfg = c = from_table(cls, to_table(cfg if cfg is not None else cls()), section)
        self.centralised = check_bool("centralised", centralised)
        self.scenario = scenario
        self.association, self.reward_sharing = association, reward_sharing
        self.observe_others, self.seed, self.device = torch_setup(observe_others, seed, device, c.torch_threads)
        keep_freed_memory()  # process-wide, as the threads: an update's activations reuse freed pages (allocator.py)
        self.view, self.pool = observation, pool
        self.world = pool_world(scenario, c.n_envs, association, reward_sharing, pool)  # (which checks the modes)
        self.n_uavs = N = scenario.n_uavs
        W, H = scenario.width, scenario.height
        self.obs_dim = observation_size(N, self.observe_others, observation, W, H)
        self.state_dim = self.world.global_state(observation).shape[1]
        self.n_nets = 1 if c.share_parameters else N
        ids = N if c.share_parameters else 0  # a shared network tells the UAVs apart by a one-hot id
        self.actor_in = self.obs_dim + ids
        # MAPPO's critic heads: one critic row per environment, its global state, out N values (no id needed)
        self.critic_heads = self.centralised and bool(getattr(c, "critic_heads", False))
        self.critic_in = self.state_dim if self.critic_heads else (
            (self.state_dim if self.centralised else self.obs_dim) + ids)
        self.episode = 0
        self.updates = 0
        self.world_seeded = False
        self.torch_gen = torch.Generator(device="cpu").manual_seed(self.seed)
        self.sample_gen = torch.Generator(device=self.device).manual_seed(self.seed + 1)
        self.actor = self._network(map_shape(W, H, observation == "map_centred"), self.actor_in, self.world.n_actions, 0.01)
        critic_map = (len(GLOBAL_MAP_CHANNELS), W, H) if self.centralised else map_shape(W, H, observation == "map_centred")
        # with heads: one network (whatever the actor's sharing) and a value per UAV
        n_values, critic_nets = (N, 1) if self.critic_heads else (1, None)
        self.critic = self._network(critic_map, self.critic_in, n_values, 1.0, n_groups=critic_nets)
        self.optimizer = Adam([*self.actor.parameters(), *self.critic.parameters()], lr=c.lr_start, eps=1e-5)
        self.value_norm = ReturnNorm()
        self._eye = torch.eye(N, device=self.device)

    def _network(self, shape, n_in: int, n_out: int, out_gain: float, n_groups: int | None = None) -> torch.nn.Module:
        """GroupMLP on the inputs (`n_groups` networks: default one per UAV or one shared); with a map view,
        on `MapEncoder`'s features of them."""
        groups = self.n_nets if n_groups is None else n_groups
        encoder = None if self.view == "position" else MapEncoder(
            groups, shape, self.torch_gen, centred=shape[1] > self.scenario.width)
        width = n_in if encoder is None else encoder.out_size(n_in)
        head = GroupMLP(groups, width, self.cfg.hidden, n_out, out_gain, self.torch_gen, self.cfg.activation,
                        self.cfg.fast_tanh)
        return map_network(encoder, head).to(self.device)

    # ---------------------------------------------------------------------------------------------
    # inputs: [B, N, F] per UAV -> [G, M, F'] for the networks (G = 1 shared with the id, M = B N; or
    # G = N, M = B) and back

    def _inputs(self, per_uav: torch.Tensor, ids: bool = True) -> torch.Tensor:
        """`ids`: append the one-hot UAV id (a shared network's input; not for masks or rewards)."""
        B, N = per_uav.shape[:2]
        if self.n_nets == 1:
            if ids:
                per_uav = torch.cat([per_uav, self._eye.expand(B, N, N)], dim=-1)
            return per_uav.reshape(1, B * N, *per_uav.shape[2:])
        return per_uav.transpose(0, 1)

    def _per_uav(self, x: torch.Tensor, B: int) -> torch.Tensor:
        """[G, M, ...] -> [B, N, ...]."""
        if self.n_nets == 1:
            return x.reshape(B, self.n_uavs, *x.shape[2:])
        return x.transpose(0, 1)

    def _observe(self, world: World) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The actor's and critic's inputs [G, M, F] (the critic's with heads: [1, B, S], a state per
        environment) and the masks [G, M, 4] of `world`'s current state."""
        obs = torch.from_numpy(world.observations(self.observe_others, self.view)).to(self.device)
        masks = torch.from_numpy(world.action_masks().astype(bool)).to(self.device)
        actor_x = self._inputs(obs)
        if self.centralised:
            state = torch.from_numpy(world.global_state(self.view)).to(self.device)
            critic_x = state[None] if self.critic_heads else self._inputs(state[:, None, :].expand(-1, self.n_uavs, -1))
        else:
            critic_x = actor_x
        return actor_x, critic_x, self._inputs(masks, ids=False)

    def _values(self, critic_x: torch.Tensor) -> torch.Tensor:
        """The critic's values [G, M] (with heads: of [1, E, S] states, E x N values in the actor's layout)."""
        v = self.critic(critic_x)
        if self.critic_heads:
            return self._inputs(v[0].unsqueeze(-1), ids=False).squeeze(-1)
        return v.squeeze(-1)

    # ---------------------------------------------------------------------------------------------
    # acting

    def policy(self, world: World) -> np.ndarray:
        """The most likely allowed move of each UAV [B, N] in `world` (a `rollout` policy: deterministic)."""
        if world.n_uavs != self.n_uavs:
            raise ValueError(f"the world has {world.n_uavs} UAVs, the learner {self.n_uavs}")
        with torch.no_grad():
            actor_x, _, masks = self._observe(world)
            a = masked_log_probs(self.actor(actor_x), masks).argmax(-1)
        return self._per_uav(a, world.n_envs).cpu().numpy()

    def action_probs(self, world: World) -> np.ndarray:
        """pi(a | o) [B, N, 4] of each UAV in `world`'s current state (masked moves: 0)."""
        with torch.no_grad():
            actor_x, _, masks = self._observe(world)
            p = masked_log_probs(self.actor(actor_x), masks).exp()
        return self._per_uav(p, world.n_envs).cpu().numpy()

    # ---------------------------------------------------------------------------------------------
    # training

    def _progress(self) -> float:
        return min(self.episode / self.cfg.episodes, 1.0)

    def train(self, n_episodes: int, should_stop=None) -> dict[str, np.ndarray]:
        """Train the next `n_episodes` (rounded up to a multiple of n_envs): one rollout of n_envs episodes,
        then one update, as many times as needed. One value per episode of each of `METRICS`.

        `should_stop` is asked before every batched step and every minibatch; if it returns true,
        `TrainingInterrupted` is raised and the learner must not be saved (reload the last checkpoint)."""
        c = self.cfg
        n_episodes = check_int("n_episodes", n_episodes, 0, 10**9)
        B = c.n_envs
        n_rollouts = -(-n_episodes // B)
        logs = {k: np.zeros(n_rollouts * B) for k in METRICS}
        for r in range(n_rollouts):
            frac = self._progress()
            lr = c.lr_start + (c.lr_end - c.lr_start) * frac
            for group in self.optimizer.param_groups:
                group["lr"] = lr
            batch, episode_logs = self._collect(should_stop)
            loss = self._update(batch, c.entropy_start + (c.entropy_end - c.entropy_start) * frac, should_stop)
            s = slice(r * B, (r + 1) * B)
            for k, v in episode_logs.items():
                logs[k][s] = v
            logs["step_size"][s] = lr
            logs["loss"][s] = loss
            self.episode += B
        return logs

    def _collect(self, should_stop) -> tuple[dict[str, torch.Tensor], dict[str, np.ndarray]]:
        """One rollout of B whole episodes: the inputs, masks, moves, log-probabilities, values and rewards,
        [T, G, M, ...], and each episode's metrics."""
        c, world, T, B = self.cfg, self.world, self.scenario.flight_time, self.cfg.n_envs
        self.world_seeded = start_rollout(world, self.pool, self.seed, self.world_seeded)
        G, M = self.n_nets, B * self.n_uavs // self.n_nets
        dev = self.device
        buf = {"actor_x": torch.empty(T, G, M, self.actor_in, device=dev),
               # IPPO's critic reads the actor's input: stored once (a map observation is thousands of floats)
               **({"critic_x": torch.empty(T, *((1, B) if self.critic_heads else (G, M)), self.critic_in, device=dev)}
                  if self.centralised else {}),
               "mask": torch.empty(T, G, M, world.n_actions, dtype=torch.bool, device=dev),
               "act": torch.empty(T, G, M, dtype=torch.int64, device=dev),
               "logp": torch.empty(T, G, M, device=dev),
               "value": torch.empty(T, G, M, device=dev),
               "reward": torch.empty(T, G, M, device=dev)}
        sum_rate, safety, bumps, coll = (np.zeros(B) for _ in range(4))
        ret = np.zeros((B, self.n_uavs))
        greedy_p = torch.zeros((), device=dev)
        with torch.no_grad():
            for t in range(T):
                if should_stop is not None and should_stop():
                    raise TrainingInterrupted(f"stopped inside the rollout of episodes {self.episode}.."
                                              f"{self.episode + B - 1}")
                actor_x, critic_x, mask = self._observe(world)
                logp_all = masked_log_probs(self.actor(actor_x), mask)
                # Gumbel-max: argmax(log pi + Gumbel noise) is a sample of pi; a masked move (-inf) never wins
                u = torch.rand(logp_all.shape, generator=self.sample_gen, device=dev).clamp_(1e-12, 1.0)
                act = (logp_all - torch.log(-torch.log(u))).argmax(-1)
                value = self._values(critic_x)
                if c.normalise_values:
                    value = value * self.value_norm.std + self.value_norm.mean
                out = world.step(self._per_uav(act, B).cpu().numpy())
                reward = torch.from_numpy(out.reward).to(dev, torch.float32)
                buf["actor_x"][t], buf["mask"][t], buf["act"][t] = actor_x, mask, act
                if self.centralised:
                    buf["critic_x"][t] = critic_x
                buf["logp"][t] = logp_all.gather(-1, act.unsqueeze(-1)).squeeze(-1)
                buf["value"][t] = value
                buf["reward"][t] = self._inputs(reward, ids=False)
                greedy_p += logp_all.max(-1).values.exp().mean()
                ret += out.reward
                sum_rate += out.link_rate.sum(axis=(1, 2))
                safety += out.safety.sum(axis=1)
                bumps += out.bump.sum(axis=1)
                coll += out.collide.sum(axis=1)
        logs = {"mean_sum_rate": sum_rate / T, "return": ret.mean(axis=1), "safety": safety, "bumps": bumps,
                "collisions": coll, "epsilon": np.full(B, 1.0 - float(greedy_p) / T)}
        return buf, logs

    def _update(self, buf: dict[str, torch.Tensor], entropy_coef: float, should_stop) -> float:
        """`epochs` passes of `minibatches` minibatches over the rollout; the mean total loss."""
        c = self.cfg
        adv = gae(buf["reward"], buf["value"], c.gamma, c.gae_lambda)
        returns = adv + buf["value"]
        if c.normalise_values:
            # the statistics take in this rollout's returns first; the old values (stored denormalised) are
            # expressed in the new normalisation, so that the clip window is around the old prediction
            self.value_norm.update(returns)
            target = (returns - self.value_norm.mean) / self.value_norm.std
            old_value = (buf["value"] - self.value_norm.mean) / self.value_norm.std
        else:
            target, old_value = returns, buf["value"]
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        G = self.n_nets
        # flatten time into the sample axis of each network: [G, T M, ...] (the critic's heads' states: [1, T B, S])
        flat = {k: v.transpose(0, 1).reshape(v.shape[1], -1, *v.shape[3:]) for k, v in buf.items()}
        adv, target, old_value = (x.transpose(0, 1).reshape(G, -1) for x in (adv, target, old_value))
        n = flat["act"].shape[1]
        # what a minibatch draws: rows (a UAV's step); with critic heads whole env steps, a step's UAVs together
        n_draws = flat["critic_x"].shape[1] if self.critic_heads else n
        per_draw = n // n_draws  # rows per env step: N with a shared actor, else 1
        size = max(1, n_draws // c.minibatches)
        flat.update(adv=adv, target=target, old_value=old_value)
        losses = []
        # the draws of one chunk: the minibatch's loss is the mean over its rows, its gradient summed chunk by
        # chunk, each chunk's mean weighted by its share of the rows, so that a chunk's tensors stay in the caches
        step = size if not c.update_chunk else max(1, c.update_chunk // per_draw // self.n_nets)
        for _ in range(c.epochs):
            order = torch.randperm(n_draws, generator=self.torch_gen).to(self.device)
            for start in range(0, n_draws - size + 1, size):
                if should_stop is not None and should_stop():
                    raise TrainingInterrupted("stopped inside an update")
                draws = order[start:start + size]
                rows = draws if per_draw == 1 else (
                    draws[:, None] * per_draw + torch.arange(per_draw, device=self.device)).reshape(-1)
                # the minibatch's rows gathered once (a map observation's rows: a fifth of an update was gathers),
                # its chunks slices of them; index_select, the same copy as v[:, rows], is 3 to 7 times faster here
                batch = {k: v.index_select(1, draws if k == "critic_x" and self.critic_heads else rows)
                         for k, v in flat.items()}
                self.optimizer.zero_grad(set_to_none=True)
                loss = 0.0
                for lo in range(0, size, step):
                    hi = min(lo + step, size)
                    chunk_loss = self._minibatch_loss(batch, lo, hi, per_draw, entropy_coef)
                    weight = (hi - lo) / size
                    (chunk_loss * weight).backward()
                    loss += float(chunk_loss.detach()) * weight
                if c.max_grad_norm > 0:
                    torch.nn.utils.clip_grad_norm_([*self.actor.parameters(), *self.critic.parameters()],
                                                   c.max_grad_norm)
                self.optimizer.step()
                losses.append(loss)
        self.updates += 1
        return float(np.mean(losses))

    def _minibatch_loss(self, batch: dict, lo: int, hi: int, per_draw: int, entropy_coef: float) -> torch.Tensor:
        """The PPO loss (the mean over its rows) of draws lo..hi - 1 of a minibatch's gathered rows (draws: rows,
        or with critic heads env steps of per_draw rows)."""
        c = self.cfg
        part = {k: v[:, lo:hi] if k == "critic_x" and self.critic_heads else v[:, lo * per_draw:hi * per_draw]
                for k, v in batch.items()}
        logp_all = masked_log_probs(self.actor(part["actor_x"]), part["mask"])
        logp = logp_all.gather(-1, part["act"].unsqueeze(-1)).squeeze(-1)
        value = self._values(part["critic_x"] if self.centralised else part["actor_x"])
        policy_loss = clipped_surrogate(logp, part["logp"], part["adv"], c.clip)
        value_loss = clipped_value_loss(value, part["old_value"], part["target"], c.value_clip)
        entropy = entropy_of(logp_all).mean()
        return policy_loss + c.value_coef * value_loss - entropy_coef * entropy

    # ---------------------------------------------------------------------------------------------
    # the warm start (init_from: experiment.warm_start checks the source and passes its actor)

    def warm_start(self, actor_state: dict) -> float:
        """Start from another learner's actor (a bc or dagger run's: the same network), then regress the critic
        on that actor's own discounted returns: init_critic_rollouts rollouts, epochs x minibatches critic-only
        Adam steps on each (value normalisation's statistics take the returns in first). The critic so learns
        V of the warm actor under this config's gamma, rewards and penalties (docs/experts.md), not the DP's
        undiscounted V. Before the first update; the episode count stays 0. The critic's last mean squared
        error (normalised units; nan without rollouts)."""
        if self.episode or self.updates:
            raise RuntimeError("a warm start is for a fresh learner, before its first update")
        self.actor.load_state_dict(actor_state)
        c = self.cfg
        params = list(self.critic.parameters())
        opt = torch.optim.Adam(params, lr=c.lr_start, eps=1e-5)
        err = float("nan")
        for _ in range(c.init_critic_rollouts):
            buf, _ = self._collect(None)
            returns = gae(buf["reward"], torch.zeros_like(buf["value"]), c.gamma, 1.0)  # Monte Carlo returns
            if c.normalise_values:
                self.value_norm.update(returns)
                returns = (returns - self.value_norm.mean) / self.value_norm.std
            G = self.n_nets
            x = buf["critic_x"] if self.centralised else buf["actor_x"]
            x = x.transpose(0, 1).reshape(x.shape[1], -1, *x.shape[3:])  # [G, T M, F] (heads: [1, T B, S])
            target = returns.transpose(0, 1).reshape(G, -1)
            n = target.shape[1]
            n_draws = x.shape[1]  # rows, or with critic heads env steps of per_draw rows (as _update)
            per_draw = n // n_draws
            size = max(1, n_draws // c.minibatches)
            for _ in range(c.epochs):
                order = torch.randperm(n_draws, generator=self.torch_gen).to(self.device)
                for start in range(0, n_draws - size + 1, size):
                    draws = order[start:start + size]
                    rows = draws if per_draw == 1 else (
                        draws[:, None] * per_draw + torch.arange(per_draw, device=self.device)).reshape(-1)
                    value = self._values(x.index_select(1, draws))
                    loss = ((value - target.index_select(1, rows)) ** 2).mean()
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    opt.step()
                    err = float(loss.detach())
        return err

    # ---------------------------------------------------------------------------------------------
    # checkpoints

    def signature(self) -> dict:
        return {"learner": "mappo" if self.centralised else "ippo", "scenario": self.scenario.to_dict(),
                "cfg": asdict(self.cfg), "association": self.association, "reward_sharing": self.reward_sharing,
                "observe_others": self.observe_others, "n_nets": self.n_nets, "actor_in": self.actor_in,
                "critic_in": self.critic_in, **map_signature(self.view, self.pool)}

    def state_dict(self) -> dict:
        """Everything a resumed run needs to continue exactly like an uninterrupted one."""
        return {"signature": self.signature(), "episode": self.episode, "updates": self.updates,
                "actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                "optimizer": self.optimizer.state_dict(), "value_norm": self.value_norm.state_dict(),
                "torch_gen": self.torch_gen.get_state(), "sample_gen": self.sample_gen.get_state(),
                "world": {"rng": torch.from_numpy(self.world.state.rng.view(np.int64).copy()),
                          "seeded": self.world_seeded},
                "pool": None if self.pool is None else self.pool.state_dict()}

    def load_state_dict(self, d: dict) -> None:
        """Restore a `state_dict`; refuses one of another scenario, configuration or shape."""
        if not isinstance(d, dict) or "signature" not in d:
            raise ValueError("not a PPO checkpoint (no 'signature' entry)")
        mine, theirs = self.signature(), dict(d["signature"])
        if isinstance(theirs.get("cfg"), dict):
            # a checkpoint from before a setting existed trained with that setting's `before` value, or its
            # default where it has none (relu and critic_heads are opt-in; fast_tanh and update_chunk were off)
            theirs["cfg"] = {**absent_values(type(self.cfg)), **theirs["cfg"]}
        diff = checkpoint.signature_diff(mine, theirs)
        if diff:
            raise ValueError(f"checkpoint does not match this learner: {', '.join(diff)} differ")
        self.episode, self.updates = int(d["episode"]), int(d["updates"])
        self.actor.load_state_dict(d["actor"])
        self.critic.load_state_dict(d["critic"])
        self.optimizer.load_state_dict(d["optimizer"])
        self.value_norm.load_state_dict(d["value_norm"])
        self.torch_gen.set_state(d["torch_gen"])
        self.sample_gen.set_state(d["sample_gen"])
        self.world.set_rng_state(d["world"]["rng"].numpy().view(np.uint64))
        self.world_seeded = bool(d["world"]["seeded"])
        if self.pool is not None:
            self.pool.load_state_dict(d["pool"], self.world)
