"""Independent tabular Q-learning (paper, Sections IV-A and V-B), one compiled loop.

Each UAV n has its own table Q[n, x, y, t, a] over its own cell (x, y), the time index t = 0..T-1 and
the four moves (independent learners: a UAV sees neither the others' positions nor their actions, and
learns from its own reward, `World` reward rule 5). With ``share_parameters`` all UAVs read and
update one table. Every step every UAV does update (11) of the paper,

    Q(s_t, a_t) <- Q(s_t, a_t) + alpha (r_t + gamma max_a Q(s_{t+1}, a) - Q(s_t, a_t)),

with no bootstrap from the terminal state t = T (the episode ends there). The action a_t updated is
the one the learner chose: when the safety controller overrides it, the override is part of the
environment's transition and its penalty part of r_t, so the learner learns not to make it necessary.

Exploration (Section IV-A): optimistic initial values plus epsilon-greedy with
epsilon = exp(-lambda * episode / episodes), lambda = 14 (`schedules.epsilon`); greedy choices break
ties towards the lowest action (up, right, down, left), in training as in `policy`.

Default initial value (``q_init = None``): an upper bound of the discounted return,
``r_max * (1 - gamma^T) / (1 - gamma)`` with r_max the largest expected per-step reward a UAV can get:
sum over users of the user's best expected rate anywhere on the map (times N with association 'all'
and team rewards, where every UAV's links count). Every estimate starts above every true value, so
the greedy choice is drawn to untried actions until they have been tried ("optimism in the face of
uncertainty"). (With fading a single step's sampled rate can exceed its expectation, so this bounds
the expected return, which is what Q estimates.)

The training loop is compiled (numba, no reference counting, no allocation inside) and steps the one
world model, `envs.world.step_env`, on a B = 1 State/Static/Out. Randomness: the world's fading
stream is stream 0 of `seed` (as `World.seed`); the learner's own draws (epsilon test, random
action) come from a separate splitmix64 stream, `channel.seed_state(seed, LEARNER_STREAM)`. Both
generator states are in `state_dict`, so training resumed from a checkpoint is bit-identical to
training without the interruption, and training in chunks is bit-identical to training at once
(the schedules are functions of the global episode index).

Measured on the paper scenario (`python -m benchmarks.bench_tabular`, one thread of a 2-core machine,
5 seeds): the paper's 800,000 episodes (40M steps) take a median 4.0 s (3.6 to 6.2 s on a shared
machine), and the greedy policy then earns 99.85 % (median; 99.35 to 99.91 %) of the exact optimum's
expected mean sum rate, with the paper's settings unchanged (alpha 0.3, gamma 0.99, lambda 14,
penalties 1, the default optimistic q_init). Its flight: up to (0, 4), right and up along the edge of
the shadow to (6, 6), up to (6, 9), circles in x 7..9, y 9..11, returns on a shortest path (Fig. 2).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..envs.channel import seed_state, uniform
from ..envs.world import World, reset_env, step_env
from ..validation import boolean, check_int, float_in, int_in, param
from .learner import METRICS
from .schedules import epsilon_nb


@dataclass
class TabularConfig:
    episodes: int = param(800_000, int_in(1, 10**9), "training episodes (paper: 800,000)")
    alpha: float = param(0.3, float_in(0.0, 1.0, lo_open=True), "constant learning rate of update (11)")
    gamma: float = param(0.99, float_in(0.0, 1.0), "discount factor")
    epsilon_decay: float = param(14.0, float_in(0.0, 1000.0), "lambda: epsilon = exp(-lambda * episode / episodes)")
    q_init: float | None = param(None, float_in(-1e9, 1e9), "initial Q-value (default: optimistic, the largest possible return)")
    share_parameters: bool = param(False, boolean(), "one table for all UAVs")


# The learner's random stream index: one no world uses (environment b of a World draws from stream b).
LEARNER_STREAM = 1 << 40


@njit(cache=True, _nrt=False)
def _train(q, table_of, landing, e0, n_episodes, episodes, alpha, gamma, decay,
           state, static, out, actions, prev, lrng, metrics):
    """Train episodes e0 .. e0 + n_episodes - 1 in place on q [tables, W, H, T, A] (A actions); one row of
    `metrics` per episode. actions [1, N] and prev [N, 2] are scratch arrays."""
    n_uavs = landing.shape[0]
    n_users = out.link_rate.shape[2]
    T = static.flight_time
    pos = state.pos
    n_actions = q.shape[4]  # the scenario's: 4 moves, 5 with hover
    for i in range(n_episodes):
        eps = epsilon_nb(float(e0 + i), float(episodes), decay)
        reset_env(0, state, landing)
        sum_rate = 0.0
        ret = 0.0
        n_safety = 0
        n_bumps = 0
        n_coll = 0
        sq_td = 0.0
        for t in range(T):
            # epsilon-greedy choice of every UAV from its own (x, y, t)
            for n in range(n_uavs):
                x = pos[0, n, 0]
                y = pos[0, n, 1]
                prev[n, 0] = x
                prev[n, 1] = y
                if uniform(lrng, 0) < eps:
                    a = int(uniform(lrng, 0) * n_actions)
                else:
                    qs = q[table_of[n], x, y, t]
                    a = 0
                    for b in range(1, n_actions):  # argmax, ties to the lowest action
                        if qs[b] > qs[a]:
                            a = b
                actions[0, n] = a
            step_env(0, actions, state, static, out)
            for n in range(n_uavs):
                for k in range(n_users):
                    sum_rate += out.link_rate[0, n, k]
            # update (11) for every UAV, on its own reward
            for n in range(n_uavs):
                r = out.reward[0, n]
                target = r
                if t + 1 < T:
                    qn = q[table_of[n], pos[0, n, 0], pos[0, n, 1], t + 1]
                    best = qn[0]
                    for b in range(1, n_actions):
                        if qn[b] > best:
                            best = qn[b]
                    target += gamma * best
                a = actions[0, n]
                cell = q[table_of[n], prev[n, 0], prev[n, 1], t]
                td = target - cell[a]
                cell[a] += alpha * td
                sq_td += td * td
                ret += r
                n_safety += out.safety[0, n]
                n_bumps += out.bump[0, n]
                n_coll += out.collide[0, n]
        row = metrics[i]
        row[0] = sum_rate / T
        row[1] = ret / n_uavs
        row[2] = n_safety
        row[3] = n_bumps
        row[4] = n_coll
        row[5] = eps
        row[6] = alpha
        row[7] = sq_td / (T * n_uavs)


def default_q_init(scenario, gamma: float, association: str = "max_snr", reward_sharing: str = "team") -> float:
    """The optimistic initial value: r_max (1 - gamma^T) / (1 - gamma) (module docstring)."""
    rates = scenario.step_expected_rate_map() if scenario.moving else scenario.expected_rate_map()[None]
    r_max = float(rates.max(axis=(0, 2, 3)).sum())  # moving users: each user's best rate at any step
    if association == "all" and reward_sharing == "team":
        r_max *= scenario.n_uavs
    T = scenario.flight_time
    horizon = T if gamma == 1.0 else (1.0 - gamma**T) / (1.0 - gamma)
    return r_max * horizon


def scenario_digest(scenario, association: str, reward_sharing: str) -> int:
    """A 63-bit fingerprint of the world a table was learned in (the scenario's physics, not its name)."""
    d = scenario.to_dict()
    d.pop("name")
    for key, default in (("links", "orthogonal"), ("idle_transmit", False), ("routes", []), ("user_speed", 0.0),
                         ("route_end", "loop"),
                         ("channel", "deterministic"), ("los_preset", "urban")):  # added later: tables learned
        if d[key] == default:                                                # before them keep their digest
            d.pop(key)
    d["association"] = association
    d["reward_sharing"] = reward_sharing
    h = hashlib.sha256(json.dumps(d, sort_keys=True).encode()).digest()
    return int.from_bytes(h[:8], "little") >> 1


class TabularLearner:
    """Independent tabular Q-learners, one per UAV (or one shared table), trained by a compiled loop.

    Args:
        scenario: the `Scenario` (with fading on, as in the paper, rewards are sampled rates).
        cfg: `TabularConfig`.
        association, reward_sharing: the world's modes (`World`).
        seed: seeds the world's fading stream and the learner's own stream.
    """

    def __init__(self, scenario, cfg: TabularConfig | None = None, association: str = "max_snr",
                 reward_sharing: str = "team", seed: int = 0):
        self.cfg = cfg = TabularConfig() if cfg is None else cfg
        self.seed = check_int("seed", seed, 0, 2**63 - 1)
        self.scenario = scenario
        self.association = association
        self.reward_sharing = reward_sharing
        self.world = World(scenario, 1, association, reward_sharing)  # (which checks the modes, once)
        self.world.reset(seed=seed)
        N, W, H, T = scenario.n_uavs, scenario.width, scenario.height, scenario.flight_time
        n_tables = 1 if cfg.share_parameters else N
        self.table_of = np.zeros(N, dtype=np.int64) if cfg.share_parameters else np.arange(N, dtype=np.int64)
        self.q_init = default_q_init(scenario, cfg.gamma, association, reward_sharing) if cfg.q_init is None \
            else float(cfg.q_init)
        self.q = np.full((n_tables, W, H, T, self.world.n_actions), self.q_init)
        self.episode = 0
        self.rng = np.array([seed_state(seed, LEARNER_STREAM)], dtype=np.uint64)
        self._landing = np.ascontiguousarray(scenario.landing, dtype=np.int64)
        self._actions = np.zeros((1, N), dtype=np.int64)
        self._prev = np.zeros((N, 2), dtype=np.int64)
        self._digest = scenario_digest(scenario, association, reward_sharing)

    # ------------------------------------------------------------------ training
    def train(self, n_episodes: int, should_stop=None) -> dict[str, np.ndarray]:
        """Train the next `n_episodes` episodes; one value per episode for each of `METRICS`.

        `should_stop` is not asked: the compiled loop cannot call back into Python, so the trainer
        keeps this learner's chunks short instead (its registry entry says `stops_inside=False`)."""
        n_episodes = check_int("n_episodes", n_episodes, 0, 10**9)
        cfg = self.cfg
        metrics = np.zeros((n_episodes, len(METRICS)))
        w = self.world
        _train(self.q, self.table_of, self._landing, self.episode, n_episodes, cfg.episodes,
               float(cfg.alpha), float(cfg.gamma), float(cfg.epsilon_decay),
               w.state, w.static, w.out, self._actions, self._prev, self.rng, metrics)
        self.episode += n_episodes
        return {name: metrics[:, i].copy() for i, name in enumerate(METRICS)}

    # ------------------------------------------------------------------ acting
    def q_values(self, n: int, x: int, y: int, t: int) -> np.ndarray:
        """The four Q-values (up, right, down, left) of UAV n in cell (x, y) at time t (a copy)."""
        return self.q[self.table_of[n], x, y, t].copy()

    def policy(self, world: World) -> np.ndarray:
        """Greedy actions [B, N] for the world's current state (argmax, ties to the lowest action)."""
        sc = world.scenario
        if (sc.width, sc.height, sc.flight_time, sc.n_uavs) != (self.scenario.width, self.scenario.height,
                                                                self.scenario.flight_time, self.scenario.n_uavs):
            raise ValueError(f"the world ({sc!r}) does not match the tables' scenario ({self.scenario!r})")
        pos = world.state.pos  # [B, N, 2]
        t = world.state.t  # [B]
        if (t >= self.scenario.flight_time).any():
            raise ValueError("the episode has ended (t = flight time): there is no action to choose")
        qs = self.q[self.table_of[None, :], pos[..., 0], pos[..., 1], t[:, None]]  # [B, N, 4]
        return np.argmax(qs, axis=-1)  # numpy's argmax takes the first of equal maxima

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, np.ndarray | int | float]:
        """Everything needed to continue training bit for bit (tables, episode counter, both RNG states)."""
        return {
            "q": self.q.copy(),
            "episode": int(self.episode),
            "learner_rng": self.rng.copy(),
            "world_rng": self.world.state.rng.copy(),
            "scenario_digest": int(self._digest),
            "q_init": float(self.q_init),
        }

    def load_state_dict(self, d: dict) -> None:
        """Restore a `state_dict`; refuses one from another scenario, mode or table layout."""
        missing = [k for k in ("q", "episode", "learner_rng", "world_rng", "scenario_digest") if k not in d]
        if missing:
            raise ValueError(f"not a TabularLearner state dict: missing {', '.join(missing)}")
        q = np.asarray(d["q"])
        if q.shape != self.q.shape:
            raise ValueError(
                f"Q-table shape {q.shape} does not match this learner's {self.q.shape} "
                f"(tables, width, height, flight time, actions): another scenario, UAV count or "
                f"share_parameters setting")
        if int(d["scenario_digest"]) != self._digest:
            raise ValueError("the state dict was trained in another scenario (or association / reward sharing) "
                             "than this learner's: its Q-values do not apply here")
        if not np.issubdtype(q.dtype, np.floating) or not np.isfinite(q).all():
            raise ValueError("the state dict's Q-table must hold finite floating-point values")
        lrng = np.asarray(d["learner_rng"])
        wrng = np.asarray(d["world_rng"])
        if lrng.shape != self.rng.shape or wrng.shape != self.world.state.rng.shape:
            raise ValueError(f"RNG states of shape {lrng.shape} / {wrng.shape} do not match "
                             f"{self.rng.shape} / {self.world.state.rng.shape}")
        episode = check_int("episode", int(d["episode"]), 0)
        self.q[...] = q
        self.episode = episode
        self.rng[:] = lrng.astype(np.uint64)
        self.world.state.rng[:] = wrng.astype(np.uint64)
        if "q_init" in d:
            self.q_init = float(d["q_init"])
