"""The paper's default is bit for bit unchanged by the world's options (issue 43: altitude, hovering and energy,
probabilistic line of sight): on every shipped config of configs/*.toml, sha256 digests of

* `world`: a seeded rollout of random actions with fading on (B = 2 environments, the whole flight): every step's
  cells, link rates, association and events, then the fading generators' state at the end;
* `rewards`: that rollout's rewards;
* `maps`: the scenario's large-scale gains and expected rates (what every reference reads);
* `reference`: the exact reference (or bracket) that the project scores against: lower, upper and the lower flights;

against the constants below, computed once from main at f8c9a41, before any of the issue's options existed.
A digest that differs means the default physics (or a reference) changed: that is a bug, unless the change is meant,
and then the constant is written again with the reason in the commit.

The references come from the project's reference cache (`certify`), so a warm cache makes this test a few seconds;
with a cold one the brackets of fleet_n8 and city30_n3 are computed once (tens of seconds)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from uavbs_marl.envs.rollout import flight_policy, rollout
from uavbs_marl.envs.world import World
from uavbs_marl.experiment import resolve
from uavbs_marl.references.bracket import MAX_ITERATIONS, TARGET_GAP, Bracket, cache_dir, cache_key, certify

ROOT = Path(__file__).parent.parent
CONFIGS = sorted(p for p in (ROOT / "configs").glob("*.toml") if p.name != "sweep.toml")  # sweep.toml: a plan
B = 2
SEED = 20260
KEYS = ("world", "rewards", "maps", "reference")


def _digest(arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str(a.dtype).encode() + str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()[:32]


def reference(sc, association: str) -> tuple[Bracket, float]:
    """The reference `certify` gives, read from the cache where it is there (`certify` checks an entry of N = 2 by
    running the joint DP again: 10 s on street_n2), and the value of its lower flights flown now by the world's
    rules with expected rates (so a cached reference is still checked against today's physics; not with shared links,
    whose world digest covers the physics)."""
    path = cache_dir() / f"{cache_key(sc.expected, association, TARGET_GAP, MAX_ITERATIONS)}.json"
    try:
        br = Bracket.from_dict(json.loads(path.read_text()))
    except (OSError, ValueError, KeyError, TypeError):
        br = certify(sc, association)
    if sc.links == "shared":  # its expected rates need the interference tables: 5 s on clusters_n2_shared
        return br, float("nan")
    flown = rollout(sc, flight_policy(br.cells), 1, 0, association, "team", expected=True).mean_sum_rate[0]
    return br, float(flown)


def fingerprint(path: Path) -> dict[str, str]:
    """The four digests of one config (module docstring)."""
    cfg = resolve(path)
    sc = cfg.resolved_scenario()
    assoc, share = cfg.env.association, cfg.env.reward_sharing
    world = World(sc.replace(fading=True), B, assoc, share)
    world.reset(seed=SEED)
    actions = np.random.default_rng(SEED).integers(0, 4, (sc.flight_time, B, sc.n_uavs)).astype(np.int64)
    steps, rewards = [], []
    for t in range(sc.flight_time):
        out = world.step(actions[t])
        steps += [world.state.pos, out.link_rate, out.served, out.safety, out.bump, out.collide, out.early_landing,
                  out.transmit]
        rewards.append(out.reward)
    steps.append(world.state.rng)
    br, flown = reference(sc, assoc)
    maps = [sc.gain_map, sc.expected_rate_map()] + ([sc.step_gain_map(), sc.step_expected_rate_map()] if sc.moving
                                                   else [])
    return {"world": _digest(steps), "rewards": _digest(rewards),
            "maps": _digest(maps),
            "reference": _digest([np.array([br.lower, br.upper, flown]), br.cells])}


# computed from main at f8c9a41 (`python tests/test_default_unchanged.py` prints them)
EXPECTED = {
    'city30_n1': {'world': 'dcc1d141284fdd8901e802318c1de0b0', 'rewards': '3d7f1b5cd20ea82383bba59e19a6372d', 'maps': '3cfb6200d0e4830619351cc3d3d20594', 'reference': 'bf2369532d1990bb2a6357041f7f0d1b'},
    'city30_n3': {'world': 'ff5be6b6c0cd1ff161988b60e1748863', 'rewards': '1a305e61dabc98ecd20532f4d4cd0eab', 'maps': '3cfb6200d0e4830619351cc3d3d20594', 'reference': '604cba72903aef67ef8f68d802d41d7d'},
    'clusters_n2': {'world': '94dead1846044063b858a2bb57b4ba7e', 'rewards': '2c7c5b6f4b449587dbdfaa78043d453d', 'maps': '7acb252900350dc67af69ce24ae4c6cd', 'reference': 'e8a6d3dc1a8bf03b9594daf0e47a511e'},
    'clusters_n2_shared': {'world': '44d523b6d9e6beab6dbd6385b67c234b', 'rewards': 'bcb0b9bc2f6c79028f90ea56b2b0d6e4', 'maps': '7acb252900350dc67af69ce24ae4c6cd', 'reference': 'f16ae2c57d80601c8909a488e2e2c9cd'},
    'family_city_n2': {'world': '902f6776deec139a2832c139b85beb2c', 'rewards': '2460329f55e40f5007c79624a6aec1eb', 'maps': '008cb3bc2a0b264101ce4d18d9f79682', 'reference': '5dc4f0460825a56103b9363d3d183bee'},
    'family_clusters_n3': {'world': '10f47921014ec4316c750371548ecd14', 'rewards': 'dd700a63096f942df82083cbff93c93f', 'maps': 'f010c71c21cbf63e080352479e193763', 'reference': '3eef377c5c97306acdfb884afd28bc59'},
    'family_uniform_n1': {'world': '92e532d57e3856d3b21ee13e9bb45b1d', 'rewards': '549dce9cdd70783ac00269d0b356ed70', 'maps': '6d58f0abdb798af9616c90bb99d64cb1', 'reference': '7fea02c97e1f1b57e16895927d990585'},
    'fleet_n4': {'world': 'e604a4d31400d3a9c536e78ddc38b093', 'rewards': 'd812f348cfc407de17994fd39a937001', 'maps': '73b691a3dc33b0ce80a667d0ef368712', 'reference': 'be5f4efffe918d1f6603eb917096f865'},
    'fleet_n8': {'world': 'b3a71c40a4ab951310903f579c54bbdc', 'rewards': 'f327f95808deebb5f24bb5511d663a93', 'maps': '73b691a3dc33b0ce80a667d0ef368712', 'reference': '231e93f68fe5efc774c2923ec25589b5'},
    'paper_n1': {'world': '8267fef11967db1355fb492253387a7d', 'rewards': 'ba14f088adacea9ec45c76811c7df04a', 'maps': '45218d1667e05c60e0b737d0772e8e4b', 'reference': '5cffdb507a289b70e7e064b3b6520cb5'},
    'paper_n2': {'world': 'e47cbb06ca054f1ed56edb23543cafe7', 'rewards': '416e29f889e61a728e8f6348bc385dce', 'maps': '45218d1667e05c60e0b737d0772e8e4b', 'reference': '04e2f52448fcfe295ad9dd51c0022553'},
    'paper_n2_shared': {'world': 'ec2014f81f293bb06d31a21e63181211', 'rewards': '416e29f889e61a728e8f6348bc385dce', 'maps': '45218d1667e05c60e0b737d0772e8e4b', 'reference': '04583acb2f0c5bf0d0915f5d01ea5eec'},
    'paper_n3': {'world': 'ad4517cf4a0e412ece34330ef5b0d88a', 'rewards': '5aa889d29c229cbb5b799dff9aae9073', 'maps': '45218d1667e05c60e0b737d0772e8e4b', 'reference': '45c7ed2d06fe9ea981c97e62c87a3b02'},
    'street_n2': {'world': '0d8e94f0b278d208bdd8921995f9bbe4', 'rewards': '0e9e603df67447abd4dde09580660b14', 'maps': 'c59ead4ba4f9fd15449ef496a4d607f9', 'reference': '5a1ee2a1b5d395e16719a16ab1fbadea'},
    # family_spread_n1 (issue 40) is later than f8c9a41: its digests from its own branch, before issue 43's options
    'family_spread_n1': {'world': '875e3cac960887c94aa7f6f3d76494fb', 'rewards': 'fb9f5d20b8ba3e5fabad68b18a2ef73a', 'maps': '0d9b334565b9a9278320b8606b71603c', 'reference': '861f4db87c353869c814eb675a441433'},
}


# The options, at their defaults: a shipped config without digests from before must set one of them
# (a new config of the paper's physics would have had a 'before'); each branch adds its keys here.
NEW_OPTIONS = {"channel": "deterministic", "hover": False, "energy": None}  # (hover, energy: absent at defaults)
# the configs of the new options, pinned from their first version (their physics is not the default's, so these
# digests guard against a later change of the option, not of the default)
PINNED = {
    "city_al_hourani_n2": {'world': 'cf2c50bbe33a4107469bbdd23cc6ef80', 'rewards': '90b82002f902aa4eea194c33ec861783',
                           'maps': '983a748e5bc270338d0babc1d00a689d', 'reference': '51024bf2ab03291ad7547d62af99e4fa'},
    "energy_n1": {'world': '60c42a3f557055effc6b921fe52b547f', 'rewards': 'e55520ead312800726d4551798794982',
                  'maps': '45218d1667e05c60e0b737d0772e8e4b', 'reference': '77ffdda2e10b04245326cf15b5b4ce32'},
}


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_default_bit_for_bit(path):
    if path.stem not in EXPECTED:
        cfg = resolve(path)
        table = cfg.resolved_scenario().to_dict()
        assert any(table.get(k, v) != v for k, v in NEW_OPTIONS.items()), (
            f"{path.name} is a new shipped config of the default physics: add its digests to EXPECTED")
        assert path.stem in PINNED, f"{path.name} is a new shipped config: add its digests to PINNED"
        assert fingerprint(path) == PINNED[path.stem]
        return
    assert fingerprint(path) == EXPECTED[path.stem]


if __name__ == "__main__":
    import time

    for p in CONFIGS:
        t0 = time.perf_counter()
        fp = fingerprint(p)
        print(f"    {p.stem!r}: {fp!r},  # {time.perf_counter() - t0:.1f} s", flush=True)
