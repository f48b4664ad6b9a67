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
   the grid or into an obstacle leaves the UAV in place (a *boundary hit*, penalised). With
   `scenario.hover`, action 4 (stay) keeps the UAV where it is: a legal step, no penalty.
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
   on the mode. Without fading the link's rate is its expectation over X. With channel al_hourani each
   link's line of sight is drawn too (probability P_LoS of its elevation angle; a number of its own,
   `channel.los_uniform`, the stream as above), its gain that of its state; association compares the mean
   gains; without fading the rate is the expectation over both (`channel.los_mixture_rate`).
5. Rewards: team, every UAV gets the total sum rate; own, each UAV the rate of the links it serves;
   difference, each UAV the sum rate minus the sum rate without it (its users served instead by the
   best of the others: the rate it adds over theirs); minus that UAV's penalties.

Shared links (scenario.links = "shared", association max_snr): every UAV transmits on one band. With
S_n = P/N d_n^-alpha 10^(X_n/10) beta_n the received power of UAV n at user k over the noise (the same
links, fading draws and shadowing as above), the user served by s gets

    R_k = log2(1 + S_s / (1 + sum_{j != s, j transmits} S_j)),

where UAV j transmits when it serves some user (or always, with scenario.idle_transmit). With one UAV
that is eq. (3) exactly. Without fading the link's rate is its expectation over every link's fading
(`envs.channel.interference_tables`). The difference reward removes UAV n altogether: its users go to
the best of the others, and its interference goes too (and a UAV that served nobody may now transmit).

Moving users (scenario.routes, user_speed, route_end): user k's position p_k(t) is a fixed function of
t (the walk along its route), and step t's rates use p_k(t + 1), where the users are when the UAVs
arrive: the gain of step t is P/N d(c, p_k(t + 1))^-alpha beta(c, p_k(t + 1)), line of sight tested
exactly for each position.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from .._numba_cache import readonly
from ..resources import check_world
from ..validation import ConfigError, check_choice, check_int
from .channel import los_uniform, rate, rayleigh, received_power, seed_state, sinr_rate, uniform
from .energy import energy_needs, step_energies

# Actions, by index (the order also breaks ties: greedy choices prefer the lower index): the paper's four moves,
# then, with `scenario.hover`, STAY (a hover in place). A scenario's action count is `n_actions(scenario)`;
# N_ACTIONS, the paper's 4, is the count of moves and the default. Actions added later (a climb and a descent
# with several altitudes) follow STAY, so that the moves keep their indices.
UP, RIGHT, DOWN, LEFT, STAY = 0, 1, 2, 3, 4
N_ACTIONS = 4  # the moves, and the action count of a scenario without hover (the paper)
MAX_ACTIONS = 5
ACTIONS = ("up", "right", "down", "left", "stay")
DX = np.array([0, 1, 0, -1, 0], dtype=np.int64)
DY = np.array([1, 0, -1, 0, 0], dtype=np.int64)


def n_actions(scenario) -> int:
    """The number of actions of `scenario`: the four moves, and STAY with hover."""
    return N_ACTIONS + 1 if getattr(scenario, "hover", False) else N_ACTIONS

# Mode codes of the compiled kernel; the names are the strings of the config and the env keywords.
ASSOC_MAX_SNR, ASSOC_ALL = 0, 1
ASSOCIATIONS = ("max_snr", "all")
SHARE_TEAM, SHARE_OWN, SHARE_DIFFERENCE = 0, 1, 2
REWARD_SHARING = ("team", "own", "difference")
LINKS_ORTHOGONAL, LINKS_SHARED = 0, 1
LINKS = ("orthogonal", "shared")

Static = namedtuple(
    "Static",
    "free_cell dist_home gain expected_rate landing_cell flight_time association reward_sharing fading "
    "rayleigh_scale boundary_penalty safety_penalty collision_penalty links idle_transmit interference_a "
    "interference_m moving step_gain step_expected_rate n_users los los_p los_gain nlos_gain n_actions "
    "move_energy hover_energy battery budget need",
)
Static.__doc__ = """The arrays and constants of a pool of P maps (P = 1: one scenario), shared by the B environments of
a World; environment b flies map state.map[b].

Per map m: free_cell [P, W, H] bool: not inside an obstacle; dist_home [P, N, W, H] int32: moves from each cell to
UAV n's landing cell; gain [P, K, W, H]: each user's large-scale gain from each cell; expected_rate [P, K, W, H]:
the link's rate averaged over the fading; n_users [P]: the map's K (a pool pads K to its largest map's; users
k >= n_users[m] do not exist on map m: no link, no rate, served by nobody). Shared by the maps: landing_cell
[W, H] bool: some UAV's landing cell (collisions do not count there); flight_time T; association ASSOC_*;
reward_sharing SHARE_*; fading: draw Rayleigh fading (else expected rates); rayleigh_scale sigma; the three
penalties; links LINKS_*; idle_transmit (shared links: a UAV serving nobody still transmits). interference_a,
interference_m [P, K, W, H, Q]: the tables of the expected rate under shared links (empty with orthogonal
links); moving: users walk routes, and step_gain, step_expected_rate [P, T, K, W, H] are the maps of each step t
(users where they are at t + 1; empty for standing users, who use gain and expected_rate). los: line of sight drawn
per link and step (channel al_hourani), with los_p, los_gain, nlos_gain [P, K, W, H] its probability and the gains
in and out of it (empty otherwise; `gain` is then their mean, for the association). n_actions: 4 moves, 5 with
hover (`n_actions`); move_energy, hover_energy: the propulsion energy in joules of a step that moves one cell and
of one that stays in place (`envs.energy`; 0 without an [energy] table). battery: [energy] budget_j > 0;
budget: that budget in J; need [P, N, T + 1, W, H]: the least energy UAV n needs for r more steps from a cell that
end on its landing cell (`energy_need`; inf where no flight gets home; [1, 1, 1, 1, 1] without a battery)."""
# map: the pool's map each environment flies (0 with one map)
# used [B, N]: the propulsion energy each UAV has spent in the episode so far (J; 0 without [energy])
State = namedtuple("State", "pos t rng map used")
# early_landing: the UAV was held on its landing cell because no excursion fits in the time left
# (rule 2). "landed" alone always means: on its landing cell with no flight left.
# transmit: with shared links, the UAV transmitted in the step (it served someone, or idle_transmit);
# always True with orthogonal links (each link its own channel: nothing to switch off).
# runner_up [B, K]: with max_snr, the UAV that would serve user k had its server not flown (the best of the
# others by large-scale gain, ties to the lower index), -1 if there is none or with association all; the
# difference reward and the rates it reads need it, so the association finds it in the same pass.
# energy [B, N]: the propulsion energy (J) of the UAV's step: move_energy after a move to another cell,
# hover_energy after a step in place (a hover or a boundary hit), 0 held landed (early landing) or without [energy].
Out = namedtuple("Out", "reward link_rate served safety bump collide early_landing transmit runner_up energy")


@njit(cache=True, inline="always")
def resolve_move(n, x, y, a, rem, free, dist):
    """Where UAV n at (x, y) ends up after choosing action a with `rem` moves left after this one.

    Returns (nx, ny, boundary_hit, safety_activation, held_on_landing_cell). Action STAY (4) stays in place
    (no boundary hit); the safety override applies to it as to a move, and is always a move home.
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
def _difference_rewards(b, n_users, served, runner_up, link_rate, reward):
    """reward[b, n] = the sum rate minus the sum rate had UAV n not flown (Wolpert and Tumer's
    difference reward), from every link's rate before the association zeroes the links that do not
    serve. A user served by n would be served by the best of the other UAVs (max_snr: the largest
    gain, ties to the lower index), so n is credited with the rate it adds over that UAV's; under
    association all (served = -1) every link adds its own rate, and the difference reward is own."""
    n_uavs = link_rate.shape[1]
    for n in range(n_uavs):
        reward[b, n] = 0.0
    for k in range(n_users):
        s = served[b, k]
        if s < 0:
            for n in range(n_uavs):
                reward[b, n] += link_rate[b, n, k]
            continue
        second = runner_up[b, k]
        reward[b, s] += link_rate[b, s, k] - (link_rate[b, second, k] if second >= 0 else 0.0)


@njit(cache=True, inline="always", _nrt=False)
def _server_without(b, k, skip, out):
    """The UAV serving user k had UAV `skip` not flown (skip = -1: as served): its server, or if that is
    `skip` the runner-up (-1 if there is no other)."""
    s = out.served[b, k]
    return s if s != skip else out.runner_up[b, k]


@njit(cache=True, inline="always", _nrt=False)
def _transmits_without(b, j, skip, n_users, out):
    """Whether UAV j transmits had UAV `skip` not flown (skip = -1: in the step as flown)."""
    if out.transmit[b, j]:
        return True  # it keeps its users without `skip`, and idle_transmit is in out.transmit already
    if skip < 0:
        return False
    for k in range(n_users):
        if out.served[b, k] == skip and out.runner_up[b, k] == j:
            return True
    return False


@njit(cache=True, inline="always", _nrt=False)
def _shared_rate(b, k, skip, m, pos, static, out):
    """User k's rate on the shared band had UAV `skip` not flown (skip = -1: as flown), on map m. With fading,
    out.link_rate[b, :, k] holds the received powers S_n of the step's draws."""
    n_users = static.n_users[m]
    s = _server_without(b, k, skip, out)
    if s < 0:
        return 0.0
    sx = pos[b, s, 0]
    sy = pos[b, s, 1]
    n_uavs = pos.shape[1]
    if static.fading:
        interference = 0.0
        for j in range(n_uavs):
            if j != s and j != skip and _transmits_without(b, j, skip, n_users, out):
                interference += out.link_rate[b, j, k]
        return sinr_rate(out.link_rate[b, s, k], interference)
    # expected: sum_q A_s[q] prod_j M_j[q] over the transmitting interferers j (channel.py)
    alone = True
    for j in range(n_uavs):
        if j != s and j != skip and _transmits_without(b, j, skip, n_users, out):
            alone = False
    if alone:
        return static.expected_rate[m, k, sx, sy]
    acc = 0.0
    for q in range(static.interference_a.shape[4]):
        p = static.interference_a[m, k, sx, sy, q]
        for j in range(n_uavs):
            if j != s and j != skip and _transmits_without(b, j, skip, n_users, out):
                p *= static.interference_m[m, k, pos[b, j, 0], pos[b, j, 1], q]
        acc += p
    return acc


@njit(cache=True, inline="always", _nrt=False)
def _serve_shared(b, state, static, out):
    """Rules 4-5 on the shared band (module docstring); returns the step's sum rate. The reward of
    difference sharing is accumulated in out.reward; the others are set by the caller."""
    pos = state.pos
    m = state.map[b]
    gain = static.gain[m]
    link_rate = out.link_rate
    n_uavs = pos.shape[1]
    n_users = static.n_users[m]
    for n in range(n_uavs):
        out.transmit[b, n] = static.idle_transmit
        out.reward[b, n] = 0.0
    for k in range(n_users):
        out.transmit[b, out.served[b, k]] = True
    if static.fading:  # received powers, drawn for every link UAV-major as with orthogonal links
        for n in range(n_uavs):
            x = pos[b, n, 0]
            y = pos[b, n, 1]
            for k in range(n_users):
                link_rate[b, n, k] = received_power(gain[k, x, y], rayleigh(uniform(state.rng, b), static.rayleigh_scale))
    total = 0.0
    for k in range(n_users):  # column k of link_rate is read (powers) before it is overwritten (rates)
        r = _shared_rate(b, k, -1, m, pos, static, out)
        if static.reward_sharing == SHARE_DIFFERENCE:
            for n in range(n_uavs):
                out.reward[b, n] += r - _shared_rate(b, k, n, m, pos, static, out)
        for n in range(n_uavs):
            link_rate[b, n, k] = r if n == out.served[b, k] else 0.0
        total += r
    return total


@njit(cache=True, inline="always", _nrt=False)
def _rate_of_draw(b, n, k, pos, gain, link_rate, sigma):
    """link_rate[b, n, k], holding link (n, k)'s uniform draw, becomes that link's faded rate."""
    link_rate[b, n, k] = rate(gain[k, pos[b, n, 0], pos[b, n, 1]], rayleigh(link_rate[b, n, k], sigma))


@njit(cache=True, inline="always", _nrt=False)
def _rate_of_los_draw(b, n, k, pos, los_p, los_gain, nlos_gain, link_rate, sigma):
    """`_rate_of_draw` with line of sight drawn (channel al_hourani): the link is in line of sight if its own
    uniform number (`channel.los_uniform`, a hash of the fading's) is below P_LoS, and then has the gain of line of
    sight, else the other one; the fading as always."""
    x, y = pos[b, n, 0], pos[b, n, 1]
    u = link_rate[b, n, k]
    g = los_gain[k, x, y] if los_uniform(u) < los_p[k, x, y] else nlos_gain[k, x, y]
    link_rate[b, n, k] = rate(g, rayleigh(u, sigma))


@njit(cache=True, inline="always", _nrt=False)
def _los_rates(b, state, static, n_users, out):
    """`_faded_rates` (the same draws, the same links computed) with line of sight drawn per link."""
    pos = state.pos
    rng = state.rng
    link_rate = out.link_rate
    m = state.map[b]
    los_p, los_gain, nlos_gain = static.los_p[m], static.los_gain[m], static.nlos_gain[m]
    sigma = static.rayleigh_scale
    difference = static.reward_sharing == SHARE_DIFFERENCE
    for n in range(pos.shape[1]):
        for k in range(n_users):
            link_rate[b, n, k] = uniform(rng, b)
    for k in range(n_users):
        s = out.served[b, k]
        if s < 0:
            for n in range(pos.shape[1]):
                _rate_of_los_draw(b, n, k, pos, los_p, los_gain, nlos_gain, link_rate, sigma)
            continue
        _rate_of_los_draw(b, s, k, pos, los_p, los_gain, nlos_gain, link_rate, sigma)
        r = out.runner_up[b, k]
        if difference and r >= 0:
            _rate_of_los_draw(b, r, k, pos, los_p, los_gain, nlos_gain, link_rate, sigma)


@njit(cache=True, inline="always", _nrt=False)
def _faded_rates(b, state, static, gain, n_users, out):
    """Orthogonal links with fading: link_rate[b, n, k] = the rate of link (n, k) under its draw, for
    every link whose rate the step reads: the server's, with difference rewards also the runner-up's,
    and every link under association all. Rule 4 draws for every link, UAV-major, and so does this, but
    a link whose rate is never read keeps its uniform number (the caller zeroes it) and skips the four
    libm calls of its rate: with N = 8 and K = 16 that leaves 16 (32 with difference rewards) of 128.
    The rates and the stream are those of computing every link, bit for bit. (Drawing only the needed
    numbers, from splitmix64's counter, measured slower than this sequential pass.)"""
    pos = state.pos
    rng = state.rng
    link_rate = out.link_rate
    n_uavs = pos.shape[1]
    sigma = static.rayleigh_scale
    difference = static.reward_sharing == SHARE_DIFFERENCE
    for n in range(n_uavs):
        for k in range(n_users):
            link_rate[b, n, k] = uniform(rng, b)
    for k in range(n_users):
        s = out.served[b, k]
        if s < 0:
            for n in range(n_uavs):
                _rate_of_draw(b, n, k, pos, gain, link_rate, sigma)
            continue
        _rate_of_draw(b, s, k, pos, gain, link_rate, sigma)
        r = out.runner_up[b, k]
        if difference and r >= 0:
            _rate_of_draw(b, r, k, pos, gain, link_rate, sigma)


@njit(cache=True, inline="always", _nrt=False)
def _serve(b, state, static, out):
    """Rules 4 and 5 (module docstring) for the UAVs where they are: association, rates, rewards."""
    pos = state.pos
    m = state.map[b]
    if static.moving:  # the users where they are at the end of step t
        gain = static.step_gain[m, state.t[b]]
        expected = static.step_expected_rate[m, state.t[b]]
    else:
        gain = static.gain[m]
        expected = static.expected_rate[m]
    link_rate = out.link_rate
    served = out.served
    runner_up = out.runner_up
    n_uavs = pos.shape[1]
    n_users = static.n_users[m]
    for k in range(n_users, gain.shape[0]):  # users the map does not have (a pool's padding): no link
        served[b, k] = -1
        runner_up[b, k] = -1
        for n in range(n_uavs):
            link_rate[b, n, k] = 0.0
    # association, and the runner-up in the same pass: a UAV that beats the best so far makes the best
    # the runner-up (it beat every earlier one, or tied and came first); one that does not may beat the
    # runner-up. Strict comparisons keep both ties at the lower index.
    for k in range(n_users):
        best = -1  # ASSOC_ALL: served by every UAV
        second = -1
        if static.association == ASSOC_MAX_SNR:
            best = 0
            best_gain = gain[k, pos[b, 0, 0], pos[b, 0, 1]]
            second_gain = 0.0
            for n in range(1, n_uavs):
                g = gain[k, pos[b, n, 0], pos[b, n, 1]]
                if g > best_gain:
                    second = best
                    second_gain = best_gain
                    best_gain = g
                    best = n
                elif second < 0 or g > second_gain:
                    second = n
                    second_gain = g
        served[b, k] = best
        runner_up[b, k] = second
    if static.links == LINKS_SHARED:
        total = _serve_shared(b, state, static, out)
    else:
        # rates (fading drawn for every link, UAV-major, so the stream does not depend on the mode);
        # first each link's rate as if it served (with fading only the links read: _faded_rates), then the
        # links that do not serve are zeroed
        if static.fading and static.los:
            _los_rates(b, state, static, n_users, out)
        elif static.fading:
            _faded_rates(b, state, static, gain, n_users, out)
        else:
            for n in range(n_uavs):
                for k in range(n_users):
                    link_rate[b, n, k] = expected[k, pos[b, n, 0], pos[b, n, 1]]
        if static.reward_sharing == SHARE_DIFFERENCE:
            _difference_rewards(b, n_users, served, runner_up, link_rate, out.reward)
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


@njit(cache=True, inline="always", _nrt=False)
def _step_energy(x, y, nx, ny, held, static):
    """The propulsion energy of a step from (x, y) to (nx, ny): a move's, a step in place's, 0 held landed."""
    if held:
        return 0.0
    if nx == x and ny == y:
        return static.hover_energy
    return static.move_energy


@njit(cache=True, inline="always", _nrt=False)
def step_env(b, actions, state, static, out):
    """Advance environment b of the batch by one time step (rules in the module docstring)."""
    pos = state.pos
    n_uavs = pos.shape[1]
    m = state.map[b]
    free = static.free_cell[m]
    dist = static.dist_home[m]
    rem = static.flight_time - state.t[b] - 1
    for n in range(n_uavs):
        x = pos[b, n, 0]
        y = pos[b, n, 1]
        nx, ny, bumped, safety, held = resolve_move(n, x, y, actions[b, n], rem, free, dist)
        e = _step_energy(x, y, nx, ny, held, static)
        if static.battery and state.used[b, n] + e > static.budget - static.need[m, n, rem, nx, ny]:
            # rule 2 for the battery: the first action, in action order, after which the energy left still gets
            # the UAV home (one exists from every state the rules let it reach)
            for a2 in range(static.n_actions):
                cx, cy, _, _, h2 = resolve_move(n, x, y, a2, rem, free, dist)
                e2 = _step_energy(x, y, cx, cy, h2, static)
                if state.used[b, n] + e2 <= static.budget - static.need[m, n, rem, cx, cy]:
                    nx, ny, held, e = cx, cy, h2, e2
                    break
            bumped = False
            safety = True
        out.energy[b, n] = e
        state.used[b, n] += e
        pos[b, n, 0] = nx
        pos[b, n, 1] = ny
        out.bump[b, n] = bumped
        out.safety[b, n] = safety
        out.early_landing[b, n] = held
        out.collide[b, n] = False
    if n_uavs > 1:
        _mark_collisions(b, pos, static.landing_cell, out.collide)
    _serve(b, state, static, out)
    state.t[b] += 1


@njit(cache=True, _nrt=False)
def score_cells(cells, state, static, out, sum_rate):
    """sum_rate[i] = the step's sum rate with the UAVs in cells[i] ([S, N, 2]), by the step's own
    rules (`static` without fading: the expected rate), in environment 0 of state/out (scratch)."""
    for i in range(cells.shape[0]):
        for n in range(cells.shape[1]):
            state.pos[0, n, 0] = cells[i, n, 0]
            state.pos[0, n, 1] = cells[i, n, 1]
            out.bump[0, n] = False
            out.safety[0, n] = False
            out.collide[0, n] = False
        _serve(0, state, static, out)
        total = 0.0
        for n in range(cells.shape[1]):
            for k in range(out.link_rate.shape[2]):
                total += out.link_rate[0, n, k]
        sum_rate[i] = total


@njit(cache=True, _nrt=False)
def pair_sum_rates(state, static, out, pair):
    """pair[x0, y0, x1, y1] = the expected sum rate with UAV 0 in (x0, y0) and UAV 1 in (x1, y1): the
    step's rules for every pair of cells (two UAVs; `static` without fading; the map of environment 0)."""
    w, h = static.free_cell.shape[1:]
    for x0 in range(w):
        for y0 in range(h):
            for x1 in range(w):
                for y1 in range(h):
                    state.pos[0, 0, 0] = x0
                    state.pos[0, 0, 1] = y0
                    state.pos[0, 1, 0] = x1
                    state.pos[0, 1, 1] = y1
                    _serve(0, state, static, out)
                    total = 0.0
                    for n in range(2):
                        for k in range(out.link_rate.shape[2]):
                            total += out.link_rate[0, n, k]
                    pair[x0, y0, x1, y1] = total


@njit(cache=True, inline="always", _nrt=False)
def reset_env(b, state, landing):
    """Start environment b's episode: every UAV on its landing cell (landing [N, 2]) at t = 0."""
    for n in range(landing.shape[0]):
        state.pos[b, n, 0] = landing[n, 0]
        state.pos[b, n, 1] = landing[n, 1]
        state.used[b, n] = 0.0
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
    """masks[b, n, a] = 1 where action a (a < static.n_actions) neither hits a boundary nor is overridden by the
    safety controller (a hover is allowed where its cell is not too far from home). Where no move is allowed (landed early) every action is marked, all being equal."""
    pos = state.pos
    for b in range(pos.shape[0]):
        rem = static.flight_time - state.t[b] - 1
        free = static.free_cell[state.map[b]]
        dist = static.dist_home[state.map[b]]
        for n in range(pos.shape[1]):
            any_ok = False
            for a in range(static.n_actions):
                x = pos[b, n, 0]
                y = pos[b, n, 1]
                nx, ny, bumped, safety, held = resolve_move(n, x, y, a, rem, free, dist)
                ok = not (bumped or safety or held)
                if ok and static.battery:  # the battery's override (rule 2) would replace it
                    ok = state.used[b, n] + _step_energy(x, y, nx, ny, held, static) <= \
                        static.budget - static.need[state.map[b], n, rem, nx, ny]
                masks[b, n, a] = ok
                any_ok = any_ok or ok
            if not any_ok:
                for a in range(static.n_actions):
                    masks[b, n, a] = 1


def flight_actions(free: np.ndarray, cells: np.ndarray, hover: bool = False, hold_last: bool = False) -> np.ndarray:
    """int [T]: the actions that fly one UAV along cells [T + 1, 2]: each step a move, or, to stay in
    place, STAY with `hover`, else the first move that is blocked (a boundary hit; on the landing cell at the
    last step every move holds the UAV there: action 0). hold_last (a battery): a stay on the landing cell at the
    last step is flown as a hold, the first move to a free neighbour (landed, it spends no energy)."""
    W, H = free.shape
    steps = np.diff(np.asarray(cells, dtype=np.int64), axis=0)
    actions = np.zeros(len(steps), dtype=np.int64)
    for t, (dx, dy) in enumerate(steps.tolist()):
        if dx == 0 and dy == 0 and hold_last and t == len(steps) - 1 and (cells[t] == cells[0]).all():
            x, y = int(cells[t][0]), int(cells[t][1])
            actions[t] = next(a for a in range(N_ACTIONS) if 0 <= x + DX[a] < W and 0 <= y + DY[a] < H
                              and free[x + DX[a], y + DY[a]])
        elif dx == 0 and dy == 0 and hover:
            actions[t] = STAY
        elif dx == 0 and dy == 0:
            x, y = int(cells[t][0]), int(cells[t][1])
            blocked = [a for a in range(N_ACTIONS) if not (0 <= x + DX[a] < W and 0 <= y + DY[a] < H
                                                            and free[x + DX[a], y + DY[a]])]
            actions[t] = blocked[0] if blocked else 0
        else:
            hit = np.flatnonzero((DX == dx) & (DY == dy))
            if len(hit) != 1:
                raise ValueError(f"cells {cells[t].tolist()} -> {cells[t + 1].tolist()} at step {t} is not one move")
            actions[t] = int(hit[0])
    return actions


def check_links(scenario, association: str, field: str = "env.association") -> None:
    """Refuse a mode the shared band does not define: association "all" gives every user a link from
    every UAV, each on its own channel; on one band those links would be one another's interference."""
    if scenario.links == "shared" and association != "max_snr":
        raise ConfigError(field, association, "must be max_snr with scenario.links = \"shared\" (with "
                          "association all every UAV serves every user: on one band there is no such link)")


def make_static(scenario, association: str = "max_snr", reward_sharing: str = "team",
                n_users: int | None = None) -> Static:
    """The arrays and constants of one scenario, or of a pool of maps (a sequence of scenarios that differ only in
    their users and obstacles, `check_pool`), in the form the compiled step takes; the user axis holds `n_users`
    (default: the pool's largest K), the users a map lacks padded as users that do not exist."""
    pool = list(scenario) if isinstance(scenario, (list, tuple)) else [scenario]
    check_pool(pool)
    first = pool[0]
    check_choice("association", association, ASSOCIATIONS)
    check_choice("reward_sharing", reward_sharing, REWARD_SHARING)
    check_links(first, association, "association")
    shared = first.links == "shared"
    moving = first.moving
    k_max = max(sc.n_users for sc in pool)
    if n_users is not None:
        if k_max > n_users:
            raise ValueError(f"a map of this pool has {k_max} users; the world's outputs hold {n_users} "
                             f"(World(n_users=...))")
        k_max = n_users

    def stack(per_map, dtype, user_axis=None):
        """One array over the pool, each map's users padded to k_max with zeros (no gain, no rate)."""
        arrays = []
        for sc in pool:
            a = np.asarray(per_map(sc), dtype=dtype)
            if user_axis is not None and a.shape[user_axis] < k_max:
                pad = [(0, 0)] * a.ndim
                pad[user_axis] = (0, k_max - a.shape[user_axis])
                a = np.pad(a, pad)
            arrays.append(a)
        return readonly(np.stack(arrays), dtype)

    battery = first.energy is not None and first.energy.budget_j > 0
    # The tables are needed for expected rates only (fading draws use the gains).
    if shared and not first.fading:
        table_a = stack(lambda sc: sc.interference_tables[0], np.float64, 0)
        table_m = stack(lambda sc: sc.interference_tables[1], np.float64, 0)
    else:
        table_a = table_m = readonly(_NO_TABLE, np.float64)
    return Static(
        free_cell=stack(lambda sc: sc.free_mask, np.bool_),
        dist_home=stack(lambda sc: sc.distance_home, np.int32),
        gain=stack(lambda sc: sc.gain_map, np.float64, 0),
        expected_rate=stack(lambda sc: sc._expected_rate, np.float64, 0),
        landing_cell=readonly(landing_mask(first), np.bool_),
        flight_time=np.int64(first.flight_time),
        association=np.int64(ASSOCIATIONS.index(association)),
        reward_sharing=np.int64(REWARD_SHARING.index(reward_sharing)),
        fading=np.bool_(first.fading),
        rayleigh_scale=np.float64(first.rayleigh_scale),
        boundary_penalty=np.float64(first.boundary_penalty),
        safety_penalty=np.float64(first.safety_penalty),
        collision_penalty=np.float64(first.collision_penalty),
        links=np.int64(LINKS.index(first.links)),
        idle_transmit=np.bool_(first.idle_transmit),
        interference_a=table_a,
        interference_m=table_m,
        moving=np.bool_(moving),
        step_gain=stack(lambda sc: sc.step_gain_map(), np.float64, 1) if moving else readonly(_NO_TABLE, np.float64),
        step_expected_rate=(stack(lambda sc: sc.step_expected_rate_map(), np.float64, 1) if moving
                            else readonly(_NO_TABLE, np.float64)),
        n_users=readonly([sc.n_users for sc in pool], np.int64),
        los=np.bool_(first.los),
        los_p=stack(lambda sc: sc.los_maps[0], np.float64, 0) if first.los else readonly(_NO_LOS, np.float64),
        los_gain=stack(lambda sc: sc.los_maps[1], np.float64, 0) if first.los else readonly(_NO_LOS, np.float64),
        nlos_gain=stack(lambda sc: sc.los_maps[2], np.float64, 0) if first.los else readonly(_NO_LOS, np.float64),
        n_actions=np.int64(n_actions(first)),
        move_energy=np.float64(step_energies(first)[0]),
        hover_energy=np.float64(step_energies(first)[1]),
        battery=np.bool_(battery),
        budget=np.float64(first.energy.budget_with_slack if battery else np.inf),
        need=stack(energy_needs, np.float64) if battery else readonly(_NO_TABLE, np.float64),
    )


# What the maps of one pool must share: everything the step reads that is not the users or the obstacles.
POOL_SHARED = ("width", "height", "flight_time", "landing", "fading", "rayleigh_scale", "boundary_penalty",
               "safety_penalty", "collision_penalty", "links", "idle_transmit", "moving", "channel", "los_preset",
               "hover", "energy")


def check_pool(pool) -> None:
    """Refuse a pool whose maps differ in more than their users and obstacles (they are one World's maps)."""
    if not pool:
        raise ValueError("a pool of maps needs at least one map")
    first = pool[0]
    for sc in pool[1:]:
        for name in POOL_SHARED:
            a, b = getattr(first, name), getattr(sc, name)
            if not np.array_equal(np.asarray(a), np.asarray(b)):
                raise ValueError(f"the maps of a pool must share {name}: {first.name} has {a!r}, {sc.name} {b!r}")
        if sc.moving and sc.n_users != first.n_users:
            raise ValueError("a pool of maps with walking users must give every map the same users' count")


_NO_TABLE = np.zeros((1, 0, 0, 0, 0))  # a pool of one map without interference tables, or without walking users
_NO_LOS = np.zeros((1, 0, 0, 0))  # a pool whose line of sight is not drawn (the deterministic channel)


def landing_mask(scenario) -> np.ndarray:
    """bool [W, H]: True on every UAV's landing cell (where UAVs may share a cell without colliding)."""
    mask = np.zeros((scenario.width, scenario.height), dtype=np.bool_)
    mask[tuple(np.asarray(scenario.landing, dtype=np.int64).reshape(-1, 2).T)] = True
    return mask


# What each UAV observes (`World.observations`): the paper's (x, y, t), or a map of the grid (`map_observations`),
# whole or centred on the UAV, then the time left.
OBSERVATIONS = ("position", "map", "map_centred")
# The channels of `World.map_observations`, in order.
MAP_CHANNELS = ("obstacles", "users", "rates", "uav", "other_uavs", "landing")
# The channels of `World.global_state` with a map view: no UAV's own.
GLOBAL_MAP_CHANNELS = ("obstacles", "users", "rates", "uavs", "landing")


# The map observations are written by compiled loops into the observation itself ([B, N, C W' H' + 1] or the
# global [B, C W H + 1]), from the pool's layers flattened to one index per cell (x H + y): in numpy they were
# fancy-indexed copies: 22 ms a call at B = 256 on family_city_n2's centred view, 1.05 ms so (measured 2026-12-23).
@njit(cache=True, _nrt=False)
def _write_map_observations(pos, t, maps, obstacles, users, rates, landing, left, w, centred, out):
    """out [B, N, C W' H' + 1]: each UAV's map (`World.map_observations`), flattened in C order, then the time
    left. Every entry is written. obstacles [P, W H], users [P, S, W H], rates [P, S', W H]."""
    n_envs, n_uavs = pos.shape[0], pos.shape[1]
    h = obstacles.shape[1] // w
    vh = 2 * h - 1 if centred else h
    plane = (2 * w - 1) * vh if centred else w * h
    for b in range(n_envs):
        m = maps[b]
        su = min(t[b], users.shape[1] - 1)
        sr = min(su, rates.shape[1] - 1)
        for n in range(n_uavs):
            o = out[b, n]
            if centred:  # beyond the grid: nowhere to fly
                ox, oy = w - 1 - pos[b, n, 0], h - 1 - pos[b, n, 1]
                o[:plane] = 1.0
                o[plane:len(MAP_CHANNELS) * plane] = 0.0
            else:
                ox, oy = 0, 0
                o[3 * plane:len(MAP_CHANNELS) * plane] = 0.0
            for x in range(w):  # a row of the grid: a run of H cells of the output, per channel
                src, dst = x * h, (ox + x) * vh + oy
                for y in range(h):
                    o[dst + y] = obstacles[m, src + y]
                for y in range(h):
                    o[plane + dst + y] = users[m, su, src + y]
                for y in range(h):
                    o[2 * plane + dst + y] = rates[m, sr, src + y]
            for k in range(n_uavs):
                cell = (ox + pos[b, k, 0]) * vh + oy + pos[b, k, 1]
                if k == n:
                    o[3 * plane + cell] = 1.0
                else:
                    o[4 * plane + cell] += 1.0
            o[5 * plane + (ox + landing[n, 0]) * vh + oy + landing[n, 1]] = 1.0
            o[len(MAP_CHANNELS) * plane] = left[b]


@njit(cache=True, _nrt=False)
def _write_global_map(pos, t, maps, obstacles, users, rates, landing, left, h, out):
    """out [B, C W H + 1]: the map seen by no UAV in particular (`World.global_state`), then the time left."""
    n_envs, n_uavs = pos.shape[0], pos.shape[1]
    plane = obstacles.shape[1]
    for b in range(n_envs):
        m = maps[b]
        su = min(t[b], users.shape[1] - 1)
        sr = min(su, rates.shape[1] - 1)
        o = out[b]
        for i in range(plane):
            o[i] = obstacles[m, i]
            o[plane + i] = users[m, su, i]
            o[2 * plane + i] = rates[m, sr, i]
            o[3 * plane + i] = 0.0
            o[4 * plane + i] = 0.0
        for k in range(n_uavs):
            o[3 * plane + pos[b, k, 0] * h + pos[b, k, 1]] += 1.0
            o[4 * plane + landing[k, 0] * h + landing[k, 1]] = 1.0
        o[len(GLOBAL_MAP_CHANNELS) * plane] = left[b]


def observation_size(n_uavs: int, observe_others: bool = False, view: str = "position", width: int = 0,
                     height: int = 0) -> int:
    """D of `World.observations`: (x, y, t), plus the other UAVs' (x, y) if observed; for a map view (on a grid of
    `width` x `height`), its C W' H' cells then the time left."""
    if view == "position":
        return 3 + (2 * (n_uavs - 1) if observe_others else 0)
    return int(np.prod(map_shape(width, height, view == "map_centred"))) + 1


def observation_high(view: str, n_users: int, n_uavs: int) -> float:
    """The largest value of any entry of `World.observations`: 1 for the position; for a map view, the most users
    or other UAVs one cell can hold."""
    return 1.0 if view == "position" else float(max(1, n_users, n_uavs - 1))


def map_shape(width: int, height: int, centred: bool = False) -> tuple[int, int, int]:
    """(C, W', H') of one UAV's map observation: the grid, or with `centred` a (2W - 1) x (2H - 1) window with the
    UAV's cell at its centre (every cell of the grid in view wherever the UAV is)."""
    return (len(MAP_CHANNELS),) + ((2 * width - 1, 2 * height - 1) if centred else (width, height))


def make_state(scenario, n_envs: int) -> State:
    return State(
        pos=np.zeros((n_envs, scenario.n_uavs, 2), dtype=np.int64),
        t=np.zeros(n_envs, dtype=np.int64),
        rng=np.zeros(n_envs, dtype=np.uint64),
        map=np.zeros(n_envs, dtype=np.int64),
        used=np.zeros((n_envs, scenario.n_uavs)),
    )


def make_out(scenario, n_envs: int, n_users: int | None = None, n_uavs: int | None = None) -> Out:
    """The per-environment outputs; `n_users`: the user axis (a pool's largest K; default the scenario's);
    `n_uavs`: the UAV axis (default the scenario's N; a reference scoring fewer UAVs' cells uses fewer)."""
    n = scenario.n_uavs if n_uavs is None else n_uavs
    k = scenario.n_users if n_users is None else n_users
    return Out(
        reward=np.zeros((n_envs, n)),
        link_rate=np.zeros((n_envs, n, k)),
        served=np.zeros((n_envs, k), dtype=np.int64),
        safety=np.zeros((n_envs, n), dtype=np.bool_),
        bump=np.zeros((n_envs, n), dtype=np.bool_),
        collide=np.zeros((n_envs, n), dtype=np.bool_),
        early_landing=np.zeros((n_envs, n), dtype=np.bool_),
        transmit=np.ones((n_envs, n), dtype=np.bool_),
        runner_up=np.zeros((n_envs, k), dtype=np.int64),
        energy=np.zeros((n_envs, n)),
    )


class World:
    """B independent environments with N UAVs each, stepped in lockstep, each flying one map of a pool.

    All B episodes have the same length (the flight time), so they start and end together. Without `maps` every
    environment flies `scenario`; with `maps` (scenarios that differ only in their users and obstacles, a
    family's draws) environment b flies map `state.map[b]` (`assign`), and `set_maps` replaces the pool's maps
    between episodes (as a family's training draws are refreshed) at no cost to the step.

    Args:
        scenario: the `Scenario` (its landing cells fix N); with `maps`, the maps' template (its grid, N, T).
        n_envs: B.
        association: "max_snr" or "all".
        reward_sharing: "team", "own" or "difference".
        maps: the pool of maps (default: `scenario` alone).
        n_users: the user axis of the outputs (default: the pool's largest K; a pool to be refreshed with maps of
            more users needs the family's largest).
    """

    def __init__(self, scenario, n_envs: int = 1, association: str = "max_snr", reward_sharing: str = "team",
                 maps=None, n_users: int | None = None):
        self.scenario = scenario
        self.n_envs = check_int("n_envs", n_envs, 1, 1 << 24)
        self.maps = [scenario] if maps is None else list(maps)
        self.n_users = max(sc.n_users for sc in self.maps) if n_users is None else int(n_users)
        check_world(scenario, self.n_envs)  # the batch arrays' memory, before allocating them
        self.association = association
        self.reward_sharing = reward_sharing
        self.state = make_state(scenario, self.n_envs)
        self.out = make_out(scenario, self.n_envs, self.n_users)
        self.set_maps(self.maps)
        self._seeded = False
        self.n_actions = n_actions(scenario)
        self._masks = np.zeros((self.n_envs, scenario.n_uavs, self.n_actions), dtype=np.uint8)
        self._landing = readonly(scenario.landing, np.int64)
        self._scale = np.array([max(scenario.width - 1, 1), max(scenario.height - 1, 1)], dtype=np.float32)

    def set_maps(self, maps) -> None:
        """Fly the pool `maps` from now on (every environment keeps its index: `assign` new ones at reset)."""
        maps = list(maps)
        check_pool([self.scenario, *maps[:1]])  # the template against the first map; make_static: the rest
        # padded to the outputs' user axis, so that no shape depends on a draw
        self.static = make_static(maps, self.association, self.reward_sharing, self.n_users)
        self.maps = maps
        self._layers = None
        if self.state.map.max(initial=0) >= len(maps):
            self.state.map[:] = 0

    def assign(self, index) -> None:
        """Environment b flies map index[b] of the pool (from its next step on; call at reset)."""
        index = np.asarray(index)
        if index.shape != (self.n_envs,) or index.dtype.kind not in "iu":
            raise ValueError(f"map indices must be integers of shape ({self.n_envs},), got {index.dtype} {index.shape}")
        if index.size and (index.min() < 0 or index.max() >= len(self.maps)):
            raise ValueError(f"map indices must be in 0..{len(self.maps) - 1}, got {index.min()}..{index.max()}")
        self.state.map[:] = index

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
        """Advance all B environments by one step. actions: int array [B, N] of 0..n_actions - 1 (0..3 the moves,
        4 stay with hover)."""
        actions = np.asarray(actions)
        if actions.shape != (self.n_envs, self.n_uavs):
            raise ValueError(f"actions must have shape (n_envs, n_uavs) = {(self.n_envs, self.n_uavs)}, "
                             f"got {actions.shape}")
        top = self.n_actions - 1
        if actions.dtype.kind not in "iu":
            raise ValueError(f"actions must be integers 0..{top}, got dtype {actions.dtype}")
        if actions.size and (actions.min() < 0 or actions.max() > top):
            raise ValueError(f"actions must be in 0..{top} ({', '.join(ACTIONS[:self.n_actions])}), "
                             f"got {actions.min()}..{actions.max()}")
        if self.done:
            raise RuntimeError("the episode has ended (t = flight time): call reset() first")
        # one array type whatever the caller's (a transposed, sliced or read-only array would compile the step again)
        step_batch(np.require(actions, np.int64, ("C", "W")), self.state, self.static, self.out)
        return self.out

    def observations(self, observe_others: bool = False, view: str = "position") -> np.ndarray:
        """float32 [B, N, D]: (x / (W-1), y / (H-1), t / T), then, if asked, the other UAVs' (x, y)
        normalised the same way in index order, all in [0, 1]. With view "map" or "map_centred": each UAV's
        `map_observations` (centred or not) flattened in C order, then `time_left()`."""
        if view != "position":
            check_choice("view", view, OBSERVATIONS)
            centred = view == "map_centred"
            sc = self.scenario
            out = np.empty((self.n_envs, self.n_uavs, observation_size(self.n_uavs, False, view, sc.width, sc.height)),
                           dtype=np.float32)
            st = self.state
            _write_map_observations(st.pos, st.t, st.map, *self._flat_layers(), self._landing, self.time_left(),
                                    sc.width, centred, out)
            return out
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

    def map_observations(self, centred: bool = False) -> np.ndarray:
        """float32 [B, N, C, W, H]: each UAV's view of its environment's map, one channel each of `MAP_CHANNELS`
        (Bayerlein et al. 2021's map-based observation): 1 inside an obstacle; the number of users in the cell
        now (walking users where they are at t); the expected sum rate a lone UAV in the cell would get in this
        step, over the map's best cell's (so in [0, 1]: where the users are heard, and how well); 1 on this
        UAV's cell; the number of other UAVs in the cell; 1 on this UAV's landing cell. With `centred`,
        [B, N, C, 2W - 1, 2H - 1] shifted so that the UAV's cell is the centre, the cells beyond the grid marked
        as obstacles. The time left is `time_left()`."""
        view = "map_centred" if centred else "map"
        shape = (self.n_envs, self.n_uavs) + map_shape(self.scenario.width, self.scenario.height, centred)
        return self.observations(view=view)[..., :-1].reshape(shape)

    def _map_layers(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The map observation's layers of every map of the pool, computed once per pool: obstacles [P, W, H];
        users [P, S, W, H], the count per cell at t = 0..T (S = T + 1 for walking users, else 1); rates
        [P, S', W, H], a lone UAV's expected sum rate of step t over the map's best cell's (S' = T, or 1)."""
        if self._layers is None:
            sc = self.scenario
            W, H, T = sc.width, sc.height, sc.flight_time
            moving = bool(self.static.moving)
            obstacles = (~self.static.free_cell).astype(np.float32)
            users = np.zeros((len(self.maps), T + 1 if moving else 1, W, H), dtype=np.float32)
            for i, mp in enumerate(self.maps):
                pos = mp.user_positions()[: users.shape[1]]  # [S, K, 2]
                ux = np.clip(np.floor(pos[..., 0]).astype(np.int64), 0, W - 1)
                uy = np.clip(np.floor(pos[..., 1]).astype(np.int64), 0, H - 1)
                steps = np.repeat(np.arange(users.shape[1]), pos.shape[1])
                np.add.at(users[i], (steps, ux.ravel(), uy.ravel()), 1.0)
            per_step = self.static.step_expected_rate if moving else self.static.expected_rate[:, None]
            rates = per_step.sum(axis=2)  # [P, S', W, H]: users padded with zeros add nothing
            best = rates.max(axis=(2, 3), keepdims=True)
            rates = np.divide(rates, best, out=np.zeros_like(rates), where=best > 0).astype(np.float32)
            self._layers = (obstacles, users, rates)
        return self._layers

    def _flat_layers(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`_map_layers` with one index per cell (x H + y): views, no copy."""
        return tuple(layer.reshape(layer.shape[:-2] + (-1,)) for layer in self._map_layers())

    def time_left(self) -> np.ndarray:
        """float32 [B]: (T - t) / T, the share of the flight still to fly (1 at reset, 0 at the end)."""
        return ((self.scenario.flight_time - self.state.t) / self.scenario.flight_time).astype(np.float32)

    def global_state(self, view: str = "position") -> np.ndarray:
        """float32 [B, 2 N + 1]: every UAV's (x / (W-1), y / (H-1)) in index order, then t / T (the PettingZoo env's
        `state()`, per environment; what a centralised critic or mixer sees). With a map view: [B, C W H + 1], the
        map of `map_observations` seen by no UAV in particular (obstacles, users, rates, the UAVs per cell, the
        landing cells; `GLOBAL_MAP_CHANNELS`), then `time_left()`."""
        if view != "position":
            check_choice("view", view, OBSERVATIONS)
            sc, st = self.scenario, self.state
            out = np.empty((self.n_envs, len(GLOBAL_MAP_CHANNELS) * sc.width * sc.height + 1), dtype=np.float32)
            _write_global_map(st.pos, st.t, st.map, *self._flat_layers(), self._landing, self.time_left(), sc.height,
                              out)
            return out
        pos = (self.state.pos.astype(np.float32) / self._scale).reshape(self.n_envs, -1)
        t = (self.state.t / self.scenario.flight_time).astype(np.float32)[:, None]
        return np.concatenate([pos, t], axis=1)

    def action_masks(self) -> np.ndarray:
        """uint8 [B, N, n_actions]: 1 for actions that neither hit a boundary nor trigger the safety controller."""
        action_masks(self.state, self.static, self._masks)
        return self._masks
