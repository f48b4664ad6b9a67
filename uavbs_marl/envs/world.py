"""The world model: B independent copies of one scenario, stepped together by compiled code.

This module is the only place where the step dynamics exist. The PettingZoo and Gymnasium faces
step a `World` of B = 1; the learners' fast paths step large B, or call `step_env` from their own
compiled loops. Everything the step needs is in three named tuples:

* `Static`: the scenario's precomputed arrays (free cells, distances home, gains, expected rates) and
  the modes and penalties, shared by all B environments;
* `State`: per environment the UAV cells, the time index and the fading generator's state;
* `Out`: per environment what the last step produced (rewards, link rates, association, events).

Step rules (documented for users in `uavbs_v0.raw_env`):

1. Each UAV's chosen move (0 up, 1 right, 2 down, 3 left) goes to the neighbouring cell. A move off
   the grid or into an obstacle leaves the UAV in place (a *boundary hit*, penalised).
2. Safety controller (paper, Section V-B): if the cell the chosen move leads to (including staying
   after a boundary hit) is farther from the landing cell than the moves left, the move is replaced
   by the first move (in action order) along a shortest path home and the safety penalty is
   charged; the boundary hit, if any, is then void. On a grid a flight home and back has an even
   number of moves, so a UAV can only be short of time on its landing cell after a boundary hit
   changed the parity; it then stays landed for the last step, with no penalty (*early landing*).
3. Two UAVs in one cell that is nobody's landing cell both pay the collision penalty.
4. After all moves, each user is served (max_snr: by the UAV with the largest large-scale gain, ties to
   the lower index; all: by every UAV on its own link). Fading X ~ Rayleigh(sigma) is drawn for every
   UAV-user link in UAV-major order, whatever the association, so the random stream does not depend
   on the mode. Without fading the link's rate is its expectation over X.
5. Rewards: team, every UAV gets the total sum rate; own, each UAV the rate of the links it serves;
   difference, each UAV the sum rate minus the sum rate without it (its users served instead by the
   best of the others: the rate it adds over theirs); minus that UAV's penalties.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from ..resources import check_world
from ..validation import check_choice, check_int
from .channel import rate, rayleigh, seed_state, uniform

# Moves, by action index (the order also breaks ties: greedy choices prefer the lower index).
UP, RIGHT, DOWN, LEFT = 0, 1, 2, 3
N_ACTIONS = 4
ACTIONS = ("up", "right", "down", "left")
DX = np.array([0, 1, 0, -1], dtype=np.int64)
DY = np.array([1, 0, -1, 0], dtype=np.int64)

# Mode codes of the compiled kernel; the names are the strings of the config and the env keywords.
ASSOC_MAX_SNR, ASSOC_ALL = 0, 1
ASSOCIATIONS = ("max_snr", "all")
SHARE_TEAM, SHARE_OWN, SHARE_DIFFERENCE = 0, 1, 2
REWARD_SHARING = ("team", "own", "difference")

Static = namedtuple(
    "Static",
    "free_cell dist_home gain expected_rate landing_cell flight_time association reward_sharing fading "
    "rayleigh_scale boundary_penalty safety_penalty collision_penalty",
)
Static.__doc__ = """The scenario's arrays and constants, shared by the B environments of a World.

free_cell [W, H] bool: not inside an obstacle; dist_home [N, W, H] int32: moves from each cell to UAV
n's landing cell; gain [K, W, H]: each user's large-scale gain from each cell; expected_rate
[K, W, H]: the link's rate averaged over the fading; landing_cell [W, H] bool: some UAV's landing
cell (collisions do not count there); flight_time T; association ASSOC_*; reward_sharing SHARE_*;
fading: draw Rayleigh fading (else expected rates); rayleigh_scale sigma; the three penalties."""
State = namedtuple("State", "pos t rng")
# early_landing: the UAV was held on its landing cell because no excursion fits in the time left
# (rule 2). "landed" alone always means: on its landing cell with no flight left.
Out = namedtuple("Out", "reward link_rate served safety bump collide early_landing")


@njit(cache=True, inline="always")
def resolve_move(n, x, y, a, rem, free, dist):
    """Where UAV n at (x, y) ends up after choosing action a with `rem` moves left after this one.

    Returns (nx, ny, boundary_hit, safety_activation, held_on_landing_cell).
    """
    w, h = free.shape
    nx = x + DX[a]
    ny = y + DY[a]
    bumped = False
    if nx < 0 or nx >= w or ny < 0 or ny >= h or not free[nx, ny]:
        nx = x
        ny = y
        bumped = True
    if dist[n, nx, ny] <= rem:
        return nx, ny, bumped, False, False
    d = dist[n, x, y]
    if d == 0:  # on the landing cell with no time for any excursion: stay landed
        return x, y, False, False, True
    for a2 in range(N_ACTIONS):
        cx = x + DX[a2]
        cy = y + DY[a2]
        if 0 <= cx < w and 0 <= cy < h and free[cx, cy] and dist[n, cx, cy] == d - 1:
            return cx, cy, False, True, False
    return x, y, False, True, False  # unreachable for a valid scenario (d - 1 neighbour exists)


# Compiled without numba's reference counting (_nrt=False): these kernels allocate nothing, and the
# atomic increments and decrements on every array of the named tuples cost more than the physics
# (measured: 250 ns against 80 ns a UAV-step). Loops elsewhere that call `step_env` do the same.
@njit(cache=True, _nrt=False)
def _mark_collisions(b, pos, landing_cell, collide):
    """Two UAVs in one cell that is nobody's landing cell: both collide."""
    n_uavs = pos.shape[1]
    for n in range(n_uavs):
        for m in range(n + 1, n_uavs):
            if pos[b, n, 0] == pos[b, m, 0] and pos[b, n, 1] == pos[b, m, 1] and not landing_cell[pos[b, n, 0], pos[b, n, 1]]:
                collide[b, n] = True
                collide[b, m] = True


@njit(cache=True, inline="always", _nrt=False)
def _difference_rewards(b, pos, gain, served, link_rate, reward):
    """reward[b, n] = the sum rate minus the sum rate had UAV n not flown (Wolpert and Tumer's
    difference reward), from every link's rate before the association zeroes the links that do not
    serve. A user served by n would be served by the best of the other UAVs (max_snr: the largest
    gain, ties to the lower index), so n is credited with the rate it adds over that UAV's; under
    association all (served = -1) every link adds its own rate, and the difference reward is own."""
    n_uavs = pos.shape[1]
    for n in range(n_uavs):
        reward[b, n] = 0.0
    for k in range(gain.shape[0]):
        s = served[b, k]
        if s < 0:
            for n in range(n_uavs):
                reward[b, n] += link_rate[b, n, k]
            continue
        second = -1
        second_gain = 0.0
        for n in range(n_uavs):
            if n != s:
                g = gain[k, pos[b, n, 0], pos[b, n, 1]]
                if second < 0 or g > second_gain:
                    second = n
                    second_gain = g
        reward[b, s] += link_rate[b, s, k] - (link_rate[b, second, k] if second >= 0 else 0.0)


@njit(cache=True, inline="always", _nrt=False)
def step_env(b, actions, state, static, out):
    """Advance environment b of the batch by one time step (rules in the module docstring)."""
    pos = state.pos
    gain = static.gain
    link_rate = out.link_rate
    served = out.served
    n_uavs = pos.shape[1]
    n_users = gain.shape[0]
    rem = static.flight_time - state.t[b] - 1
    for n in range(n_uavs):
        nx, ny, bumped, safety, held = resolve_move(
            n, pos[b, n, 0], pos[b, n, 1], actions[b, n], rem, static.free_cell, static.dist_home)
        pos[b, n, 0] = nx
        pos[b, n, 1] = ny
        out.bump[b, n] = bumped
        out.safety[b, n] = safety
        out.early_landing[b, n] = held
        out.collide[b, n] = False
    if n_uavs > 1:
        _mark_collisions(b, pos, static.landing_cell, out.collide)
    # association
    for k in range(n_users):
        best = -1  # ASSOC_ALL: served by every UAV
        if static.association == ASSOC_MAX_SNR:
            best = 0
            best_gain = gain[k, pos[b, 0, 0], pos[b, 0, 1]]
            for n in range(1, n_uavs):
                g = gain[k, pos[b, n, 0], pos[b, n, 1]]
                if g > best_gain:
                    best_gain = g
                    best = n
        served[b, k] = best
    # rates (fading drawn for every link, UAV-major, so the stream does not depend on the mode);
    # first every link's rate as if it served, then the links that do not serve are zeroed
    for n in range(n_uavs):
        x = pos[b, n, 0]
        y = pos[b, n, 1]
        for k in range(n_users):
            if static.fading:
                link_rate[b, n, k] = rate(gain[k, x, y], rayleigh(uniform(state.rng, b), static.rayleigh_scale))
            else:
                link_rate[b, n, k] = static.expected_rate[k, x, y]
    if static.reward_sharing == SHARE_DIFFERENCE:
        _difference_rewards(b, pos, gain, served, link_rate, out.reward)
    total = 0.0
    for n in range(n_uavs):
        for k in range(n_users):
            if served[b, k] >= 0 and served[b, k] != n:
                link_rate[b, n, k] = 0.0
            total += link_rate[b, n, k]
    for n in range(n_uavs):
        if static.reward_sharing == SHARE_TEAM:
            rew = total
        elif static.reward_sharing == SHARE_OWN:
            rew = 0.0
            for k in range(n_users):
                rew += link_rate[b, n, k]
        else:
            rew = out.reward[b, n]
        if out.bump[b, n]:
            rew -= static.boundary_penalty
        if out.safety[b, n]:
            rew -= static.safety_penalty
        if out.collide[b, n]:
            rew -= static.collision_penalty
        out.reward[b, n] = rew
    state.t[b] += 1


@njit(cache=True, inline="always", _nrt=False)
def reset_env(b, state, landing):
    """Start environment b's episode: every UAV on its landing cell (landing [N, 2]) at t = 0."""
    for n in range(landing.shape[0]):
        state.pos[b, n, 0] = landing[n, 0]
        state.pos[b, n, 1] = landing[n, 1]
    state.t[b] = 0


@njit(cache=True, _nrt=False)
def reset_batch(state, landing):
    for b in range(state.t.shape[0]):
        reset_env(b, state, landing)


@njit(cache=True, _nrt=False)
def step_batch(actions, state, static, out):
    for b in range(state.t.shape[0]):
        step_env(b, actions, state, static, out)


@njit(cache=True, _nrt=False)
def action_masks(state, static, masks):
    """masks[b, n, a] = 1 where action a neither hits a boundary nor is overridden by the safety
    controller. Where no move is allowed (landed early) every action is marked, all being equal."""
    pos = state.pos
    for b in range(pos.shape[0]):
        rem = static.flight_time - state.t[b] - 1
        for n in range(pos.shape[1]):
            any_ok = False
            for a in range(N_ACTIONS):
                _, _, bumped, safety, held = resolve_move(
                    n, pos[b, n, 0], pos[b, n, 1], a, rem, static.free_cell, static.dist_home)
                ok = not (bumped or safety or held)
                masks[b, n, a] = ok
                any_ok = any_ok or ok
            if not any_ok:
                for a in range(N_ACTIONS):
                    masks[b, n, a] = 1


def make_static(scenario, association: str = "max_snr", reward_sharing: str = "team") -> Static:
    """The arrays and constants of one scenario in the form the compiled step takes."""
    check_choice("association", association, ASSOCIATIONS)
    check_choice("reward_sharing", reward_sharing, REWARD_SHARING)
    return Static(
        free_cell=np.ascontiguousarray(scenario.free_mask, dtype=np.bool_),
        dist_home=np.ascontiguousarray(scenario.distance_home, dtype=np.int32),
        gain=np.ascontiguousarray(scenario.gain_map, dtype=np.float64),
        expected_rate=np.ascontiguousarray(scenario._expected_rate, dtype=np.float64),
        landing_cell=landing_mask(scenario),
        flight_time=np.int64(scenario.flight_time),
        association=np.int64(ASSOCIATIONS.index(association)),
        reward_sharing=np.int64(REWARD_SHARING.index(reward_sharing)),
        fading=np.bool_(scenario.fading),
        rayleigh_scale=np.float64(scenario.rayleigh_scale),
        boundary_penalty=np.float64(scenario.boundary_penalty),
        safety_penalty=np.float64(scenario.safety_penalty),
        collision_penalty=np.float64(scenario.collision_penalty),
    )


def landing_mask(scenario) -> np.ndarray:
    """bool [W, H]: True on every UAV's landing cell (where UAVs may share a cell without colliding)."""
    mask = np.zeros((scenario.width, scenario.height), dtype=np.bool_)
    mask[tuple(np.asarray(scenario.landing, dtype=np.int64).reshape(-1, 2).T)] = True
    return mask


def observation_size(n_uavs: int, observe_others: bool = False) -> int:
    """D of `World.observations`: (x, y, t), plus the other UAVs' (x, y) if observed."""
    return 3 + (2 * (n_uavs - 1) if observe_others else 0)


def make_state(scenario, n_envs: int) -> State:
    return State(
        pos=np.zeros((n_envs, scenario.n_uavs, 2), dtype=np.int64),
        t=np.zeros(n_envs, dtype=np.int64),
        rng=np.zeros(n_envs, dtype=np.uint64),
    )


def make_out(scenario, n_envs: int) -> Out:
    n, k = scenario.n_uavs, scenario.n_users
    return Out(
        reward=np.zeros((n_envs, n)),
        link_rate=np.zeros((n_envs, n, k)),
        served=np.zeros((n_envs, k), dtype=np.int64),
        safety=np.zeros((n_envs, n), dtype=np.bool_),
        bump=np.zeros((n_envs, n), dtype=np.bool_),
        collide=np.zeros((n_envs, n), dtype=np.bool_),
        early_landing=np.zeros((n_envs, n), dtype=np.bool_),
    )


class World:
    """B independent copies of one scenario with N UAVs each, stepped in lockstep.

    All B episodes have the same length (the flight time), so they start and end together.

    Args:
        scenario: the `Scenario` (its landing cells fix N).
        n_envs: B.
        association: "max_snr" or "all".
        reward_sharing: "team", "own" or "difference".
    """

    def __init__(self, scenario, n_envs: int = 1, association: str = "max_snr", reward_sharing: str = "team"):
        self.scenario = scenario
        self.n_envs = check_int("n_envs", n_envs, 1, 1 << 24)
        check_world(scenario, self.n_envs)  # the batch arrays' memory, before allocating them
        self.association = association
        self.reward_sharing = reward_sharing
        self.static = make_static(scenario, association, reward_sharing)
        self.state = make_state(scenario, self.n_envs)
        self.out = make_out(scenario, self.n_envs)
        self._seeded = False
        self._masks = np.zeros((self.n_envs, scenario.n_uavs, N_ACTIONS), dtype=np.uint8)
        self._landing = np.ascontiguousarray(scenario.landing, dtype=np.int64)
        self._scale = np.array([max(scenario.width - 1, 1), max(scenario.height - 1, 1)], dtype=np.float32)

    @property
    def n_uavs(self) -> int:
        return self.scenario.n_uavs

    @property
    def t(self) -> int:
        """The common time index of the batch (0 after reset, T at the end)."""
        return int(self.state.t[0])

    @property
    def done(self) -> bool:
        return self.t >= self.scenario.flight_time

    def seed(self, seed: int, stream: int = 0) -> None:
        """Environment b draws its fading from stream `stream + b` of `seed`. So a World of B = 1
        seeded (s, stream=b) flies exactly as member b of a batch seeded s (the PettingZoo env's
        ``reset(seed=s, options={"stream": b})``)."""
        self.state.rng[:] = [seed_state(seed, stream + b) for b in range(self.n_envs)]
        self._seeded = True

    def set_rng_state(self, rng: np.ndarray) -> None:
        """Continue the fading streams from a saved `state.rng` (a checkpoint), as if seeded."""
        rng = np.asarray(rng)
        if rng.shape != self.state.rng.shape:
            raise ValueError(f"fading generator state must have shape {self.state.rng.shape}, got {rng.shape}")
        self.state.rng[:] = rng.astype(np.uint64, copy=False)
        self._seeded = True

    def reset(self, seed: int | None = None) -> None:
        """UAVs back on their landing cells at t = 0. Without a seed the fading streams continue
        (an unseeded first reset draws a seed from the OS)."""
        if seed is not None:
            self.seed(seed)
        elif not self._seeded:
            self.seed(int(np.random.SeedSequence().entropy % (1 << 63)))
        reset_batch(self.state, self._landing)

    def step(self, actions) -> Out:
        """Advance all B environments by one step. actions: int array [B, N] of 0..3."""
        actions = np.asarray(actions)
        if actions.shape != (self.n_envs, self.n_uavs):
            raise ValueError(f"actions must have shape (n_envs, n_uavs) = {(self.n_envs, self.n_uavs)}, "
                             f"got {actions.shape}")
        if actions.dtype.kind not in "iu":
            raise ValueError(f"actions must be integers 0..3, got dtype {actions.dtype}")
        if actions.size and (actions.min() < 0 or actions.max() >= N_ACTIONS):
            raise ValueError(f"actions must be in 0..3 (up, right, down, left), got {actions.min()}..{actions.max()}")
        if self.done:
            raise RuntimeError("the episode has ended (t = flight time): call reset() first")
        step_batch(actions.astype(np.int64, copy=False), self.state, self.static, self.out)
        return self.out

    def observations(self, observe_others: bool = False) -> np.ndarray:
        """float32 [B, N, D]: (x / (W-1), y / (H-1), t / T), then, if asked, the other UAVs' (x, y)
        normalised the same way in index order. All in [0, 1]."""
        own = self.state.pos.astype(np.float32) / self._scale  # [B, N, 2]
        t = np.broadcast_to((self.state.t.astype(np.float32) / self.scenario.flight_time)[:, None, None],
                            (self.n_envs, self.n_uavs, 1))
        parts = [own, t]
        if observation_size(self.n_uavs, observe_others) > 3:
            n = self.n_uavs
            idx = np.array([[m for m in range(n) if m != i] for i in range(n)])  # [N, N-1]
            others = own[:, idx, :].reshape(self.n_envs, n, 2 * (n - 1))
            parts.append(others)
        return np.concatenate(parts, axis=-1)

    def global_state(self) -> np.ndarray:
        """float32 [B, 2 N + 1]: every UAV's (x / (W-1), y / (H-1)) in index order, then t / T (the
        PettingZoo env's `state()`, per environment; what a centralised critic or mixer sees)."""
        pos = (self.state.pos.astype(np.float32) / self._scale).reshape(self.n_envs, -1)
        t = (self.state.t / self.scenario.flight_time).astype(np.float32)[:, None]
        return np.concatenate([pos, t], axis=1)

    def action_masks(self) -> np.ndarray:
        """uint8 [B, N, 4]: 1 for moves that neither hit a boundary nor trigger the safety controller."""
        action_masks(self.state, self.static, self._masks)
        return self._masks
