"""Regenerate the experiment files in configs/ (except paper_n1.toml, written by hand from the paper).

    python configs/generate.py            # write the files
    python configs/generate.py --check    # exit 1 if a file differs from what the code generates

Each file is the resolved configuration of one experiment; the random city is drawn from a fixed seed
by `Scenario.random`, so rerunning this script reproduces the files exactly.
"""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # the checkout's package, whatever is installed
from uavbs_marl import Scenario  # noqa: E402
from uavbs_marl.config import config_from_dict  # noqa: E402
from uavbs_marl.envs.energy import Energy  # noqa: E402
from uavbs_marl.validation import dump_toml  # noqa: E402

HERE = Path(__file__).parent
CHECK = "--check" in sys.argv[1:]
STALE = []


def write(name: str, scenario: Scenario, note: str, env: dict | None = None, learners: dict | None = None) -> None:
    """learners: {learner: the hyperparameters that differ from its defaults}."""
    learners = learners or {}
    cfg = config_from_dict({"scenario": scenario.replace(name=name).to_dict(), "env": env or {}, **learners})
    text = "".join(f"# {line}\n" if line else "#\n" for line in note.strip().splitlines())
    path, content = HERE / f"{name}.toml", text + "\n" + _compact(cfg, learners)
    if CHECK:
        if not path.exists() or path.read_text() != content:
            STALE.append(path.name)
        return
    path.write_text(content)
    print(path)


def _compact(cfg, learners: dict) -> str:
    """TOML with one row per line for point lists (what tomli-w writes is valid, but tall)."""
    # The world and the modes; of the learners' hyperparameters only those that differ from the
    # defaults (the paper's), as validated by the loader.
    data = {k: v for k, v in cfg.to_dict().items() if k in ("scenario", "energy", "env")}
    for learner, changed in learners.items():
        data[learner] = {k: v for k, v in cfg.to_dict()[learner].items() if k in changed}
    sc = data["scenario"]
    lists = {k: sc.pop(k) for k in ("users", "obstacles", "landing")}
    body = dump_toml(data)
    rows = "".join(f"{k} = [\n" + "".join(f"    {v},\n" for v in lists[k]) + "]\n" for k in lists)
    return body.replace("[scenario]\n", "[scenario]\n" + rows, 1)


paper = Scenario.paper()
write("paper_n2", paper.replace(landing=np.array([[0, 0], [1, 0]])), """
The paper's map (Fig. 2) served by two UAVs. Both take off from the paper's depot in the lower left
corner, on neighbouring cells (0, 0) and (1, 0), and land where they started: one depot, as a
fleet of base stations would be launched; only the number of UAVs changes against the paper.
""")
write("paper_n3", paper.replace(landing=np.array([[0, 0], [1, 0], [0, 1]])), """
The paper's map served by three UAVs, from the paper's depot: cells (0, 0), (1, 0) and (0, 1),
the three cells of the lower left corner, each UAV landing where it started.
""")
city = Scenario.random(30, 30, n_users=4, n_obstacles=4, seed=2018, altitude=20.0, snr_db=paper.snr_db)
# The DQN's replay memory and target period are counted in transitions and gradient steps; their
# defaults were set for T = 50 (the last 1,000 episodes; a target copy every 200 episodes). With
# T = 116 the same counts cover 2.3 times fewer episodes, so they are scaled by 116 / 50.
CITY_DQN = {"replay_size": 116_000, "target_every": 1_160}
CITY_DQN_NOTE = """
DQN: replay_size and target_every are the defaults (set for T = 50) scaled by T / 50, so that they
span the same number of episodes as on the paper's map: the last 1,000 episodes in memory, a target
copy every 200 episodes. With the defaults, 27,000 episodes reached 98.0, 90.8 and 96.5 % of the
optimum (seeds 0, 1, 2); scaled, 99.0, 98.7 and 98.6 %.
"""
# The DQN's step sizes, exploration and minibatch on city30_n1: the best of `python -m uavbs_marl.tune`'s 20
# trials x 3 seeds (docs/cluster.md), adopted because it beat the paper's setting on fresh seeds 3, 4 and 5 at
# the config's 27,000 episodes, on average and at the worst seed. Exactly the values the check ran.
CITY30_N1_TUNED = {"lr_start": 0.007541290506602471, "lr_end": 0.00012180931644265337,
                   "epsilon_decay": 12.978865149450282, "batch_size": 256}
CITY30_N1_TUNED_NOTE = """
DQN: lr_start, lr_end, epsilon_decay and batch_size are the best setting of the Tune search (20 trials x
3 seeds of 13,500 episodes; docs/cluster.md), adopted because it beat the paper's setting (0.005 ->
0.00005, 14, 128) on fresh seeds 3, 4, 5 at 27,000 episodes: normalised score 0.972 (min 0.943) against
0.921 (min 0.872).
"""
# VDN and QMIX share the DQN's replay memory and target network, counted the same way: the same scaling.
CITY_VD_NOTE = "VDN and QMIX: the same scaling (they share the DQN's replay memory and target network).\n"
write("city30_n1", city, f"""
The paper's larger experiment (Section VI): 30 x 30 cells, four users and four obstacles placed at
random (Scenario.random, seed 2018), radio as in the paper map. The flight time T = {city.flight_time} is twice
the flight distance to the farthest free cell, so every cell can be visited and the UAV returns.
""" + CITY_DQN_NOTE + CITY30_N1_TUNED_NOTE, learners={"dqn": {**CITY_DQN, **CITY30_N1_TUNED}})
write("city30_n3", city.with_n_uavs(3).replace(landing=np.array([[0, 0], [1, 0], [0, 1]])), """
The 30 x 30 city of city30_n1 served by three UAVs from the depot in the lower left corner,
cells (0, 0), (1, 0), (0, 1).
""" + CITY_DQN_NOTE + CITY_VD_NOTE, learners={"dqn": CITY_DQN, "vdn": CITY_DQN, "qmix": CITY_DQN})
clusters = Scenario(
    width=20, height=20, flight_time=40,
    users=np.array([[2.5, 17.5], [4.0, 16.0], [3.0, 15.0], [17.5, 2.5], [16.0, 4.0], [15.0, 3.0]]),
    obstacles=np.array([[8.0, 8.0, 12.0, 12.0, 20.0]]),
    landing=np.array([[9, 7], [10, 7]]), cell_size=5.0, snr_db=30.0)
write("clusters_n2", clusters, """
Coordination matters: two clusters of three users in opposite corners (upper left and lower right)
of a 20 x 20 map with a tower in the middle; two UAVs start from the depot just below the tower,
cells (9, 7) and (10, 7). Cells are 5 m (the map is 100 m a side, so distance matters as much as
shadowing) and P/N is 30 dB. With T = 40 one UAV can reach one cluster and come back, not serve
both: the joint optimum (9.37 bit/s/Hz) is 1.84 times the best single UAV (5.08), so the UAVs
must split up, one to each cluster.
""")

# Fleets: eight clusters of two users on a ring around a central depot of a 40 x 40 map, four
# 60 m towers between the clusters. With T = 60 a UAV reaches one cluster (or two neighbouring
# ones) and comes back, so the team's value grows with the fleet up to one UAV per cluster.
FLEET_CLUSTERS = [(5, 5), (20, 4), (35, 5), (36, 20), (35, 35), (20, 36), (5, 35), (4, 20)]
FLEET_DEPOT = [[18, 19], [19, 19], [20, 19], [21, 19], [18, 20], [19, 20], [20, 20], [21, 20]]
fleet = Scenario(
    width=40, height=40, flight_time=60,
    users=np.array([u for cx, cy in FLEET_CLUSTERS for u in ([cx - 1.5, cy + 0.5], [cx + 1.0, cy - 1.5])]),
    obstacles=np.array([[12.0, 12.0, 15.0, 15.0, 60.0], [25.0, 12.0, 28.0, 15.0, 60.0],
                        [25.0, 25.0, 28.0, 28.0, 60.0], [12.0, 25.0, 15.0, 28.0, 60.0]]),
    landing=np.array(FLEET_DEPOT), cell_size=10.0, snr_db=30.0)
FLEET_NOTE = """
A fleet: 16 users in eight clusters of two on a ring around the depot at the centre of a 40 x 40
map (cells of 10 m, P/N 30 dB), four 60 m towers between the clusters casting long shadows. With
T = 60 a UAV can fly out to about one cluster and back, so each UAV added serves a cluster better
until there is one per cluster. The joint optimum (certified to within 1e-6 by
python -m uavbs_marl.reference) is 8.99 bit/s/Hz for four UAVs and 12.22 for eight, 1.36 times as
much; random moves earn 1.70 with eight (expected rates).
"""
write("fleet_n4", fleet.with_n_uavs(4).replace(landing=np.array(FLEET_DEPOT[:4])), FLEET_NOTE
      + "\nFour UAVs from the depot's lower row, cells (18, 19) to (21, 19).\n")
write("fleet_n8", fleet, FLEET_NOTE + "\nEight UAVs from the depot's two rows, cells (18..21, 19) and (18..21, 20).\n")

# Streets: a 30 x 30 city of nine 6 x 6 blocks (cells of 5 m), three cells of street between them;
# the blocks alternate 40 m towers (the UAVs fly around them) and 15 m houses (they only shadow).
BLOCKS = [(x0, y0) for y0 in (3, 12, 21) for x0 in (3, 12, 21)]
street = Scenario(
    width=30, height=30, flight_time=60, cell_size=5.0, snr_db=30.0,
    obstacles=np.array([[x0, y0, x0 + 6, y0 + 6, 40.0 if i % 2 == 0 else 15.0] for i, (x0, y0) in enumerate(BLOCKS)]),
    users=np.array([[10.5, 1.5], [1.5, 19.5], [10.5, 10.5], [28.5, 28.5]]),
    routes=[[[10.5, 28.5]],                                  # up the street x = 10.5 and back
            [[28.5, 19.5]],                                  # along the street y = 19.5 and back
            [[19.5, 10.5], [19.5, 19.5], [10.5, 19.5]],      # around the central block
            [[19.5, 28.5], [19.5, 19.5], [28.5, 19.5]]],     # around the upper right block
    user_speed=0.5, route_end="bounce", landing=np.array([[0, 0], [1, 0]]))
write("street_n2", street, """
Moving users: a 30 x 30 city of nine blocks (cells of 5 m, P/N 30 dB) with streets three cells wide
between them; the blocks alternate 40 m towers, which the UAVs fly around, and 15 m houses, which
only shadow. Four users walk the streets at 0.5 cells (2.5 m) per step, turning back at their
route's end: one up the street x = 10.5, one along y = 19.5, two around a block. Line of sight is
tested exactly at every position. Two UAVs from the lower left corner, cells (0, 0) and (1, 0),
T = 60. The users' positions are functions of t, so (x, y, t) stays the state and the joint optimum
is exact: 2.00 bit/s/Hz (the best single UAV 1.52; random moves 0.07, measured with
python -m uavbs_marl.reference, expected rates).
""")

write("energy_n1", paper.replace(hover=True, energy=Energy(step_s=0.04, budget_j=390.0)), """
The paper's map with the stay action and the propulsion energy of a rotary-wing UAV (Zeng, Xu and Zhang 2019;
docs/models.md, "Hovering and propulsion energy"). A step lasts 0.04 s, so a move of one 1 m cell is flown at
25 m/s, where the rotors draw P(25) = 249.0 W against P(0) = 168.5 W hovering: a move costs 9.96 J, a hover 6.74 J.
The battery, 390 J, is less than the 498 J of the paper's flight, 50 moves: the UAV must spend at least 31 of its
50 steps in place (34 if it does not land a step early). Its two objectives: the sum rate under the battery (the
reference), and the bits per joule (summary.json's optimal_bits_per_joule, by Dinkelbach's method).
""")

if CHECK:
    if STALE:
        print("stale (run python configs/generate.py): " + ", ".join(STALE), file=sys.stderr)
        sys.exit(1)
    print("configs are current")

# Co-channel interference: the same two maps with every UAV on one band (docs/models.md). The
# references come from the exact expected SINR rates of every pair of cells (benchmarks/interference.py).
SHARED_NOTE = """
Every UAV transmits on one band: a served user's rate is log2(1 + SINR), the other transmitting UAV's
signal counting as interference (a UAV that serves nobody is silent). The exact joint optimum uses
the expected SINR rates of every pair of cells (benchmarks/interference.py).
"""
write("paper_n2_shared", paper.replace(landing=np.array([[0, 0], [1, 0]]), links="shared"),
      "paper_n2 (the paper's map, two UAVs from its depot) with co-channel interference.\n" + SHARED_NOTE)
write("clusters_n2_shared", clusters.replace(links="shared"),
      "clusters_n2 (two clusters in opposite corners, two UAVs) with co-channel interference.\n" + SHARED_NOTE)
