"""Reading metrics.csv for plots: exact per episode, or block means in bounded memory; the
trajectory figure with moving users."""

import numpy as np

from uavbs_marl import Scenario, plots
from uavbs_marl.experiment import MetricsFile
from uavbs_marl.plots import _Bins, read_metrics, smooth


def write_run(tmp_path, n_tab=5000, n_dqn=300):
    mf = MetricsFile(tmp_path / "metrics.csv")
    rng = np.random.default_rng(0)
    data = {}
    for kind, n in (("tabular", n_tab), ("dqn", n_dqn)):
        m = {c: rng.random(n) for c in ("mean_sum_rate", "return", "safety", "bumps", "collisions",
                                        "epsilon", "step_size", "loss")}
        for start in range(0, n, 700):  # appended in chunks, as training does
            mf.append(kind, start, {c: v[start:start + 700] for c, v in m.items()})
        data[kind] = m
    return data


def test_full_read_returns_every_episode(tmp_path):
    data = write_run(tmp_path)
    got = read_metrics(tmp_path)
    for kind, m in data.items():
        assert np.array_equal(got[kind]["episode"], np.arange(len(m["mean_sum_rate"])))
        np.testing.assert_allclose(got[kind]["mean_sum_rate"], m["mean_sum_rate"], rtol=1e-5)  # %.6g


def test_binned_read_averages_blocks(tmp_path):
    data = write_run(tmp_path, n_tab=4096)
    got = read_metrics(tmp_path, max_points=100)["tabular"]
    n = len(got["episode"])
    assert 100 <= n <= 200
    block = 4096 // n
    assert 4096 % n == 0
    expected = data["tabular"]["mean_sum_rate"].reshape(n, block).mean(axis=1)
    np.testing.assert_allclose(got["mean_sum_rate"], expected, rtol=1e-5)
    np.testing.assert_allclose(got["episode"], np.arange(4096).reshape(n, block).mean(axis=1))


def test_bins_any_chunking_gives_the_same_means():
    x = np.arange(10_000, dtype=float)[:, None]
    ref = _Bins(1, 50)
    ref.add(x)
    for parts in (3, 17, 1000):
        b = _Bins(1, 50)
        for chunk in np.array_split(x, parts):
            b.add(chunk)
        assert b.block == ref.block and np.array_equal(b.means(), ref.means())
    assert len(ref.means()) <= 100


def test_smooth_is_a_moving_mean():
    v = np.arange(10, dtype=float)
    s = smooth(v, 4)
    assert s[3] == np.mean(v[0:4]) and s[9] == np.mean(v[6:10]) and s[0] == 0.0 and s[1] == 0.5


def test_trajectory_figure_shows_routes_and_marked_steps(tmp_path, monkeypatch):
    """fig2_trajectory of moving users: every panel has the routes and the users' and UAVs' positions at
    T/4, T/2, 3T/4; with standing users none of that."""
    drawn = []
    monkeypatch.setattr(plots, "save_figure", lambda fig, path: drawn.append(fig) or path)
    flight = [[0, 0], [0, 1]] * 25 + [[0, 0]]  # T = 50 moves up and back
    summary = {"learners": {"tabular": {"trajectory": {"uav_0": flight}, "episodes": 10, "mean_sum_rate": 1.0}},
               "reference": {"trajectory": {"uav_0": flight}, "lower": 1.2, "upper": 1.2, "gap": 0.0}}
    moving = Scenario.paper().replace(routes=[[[2.0, 12.0]], []], user_speed=1.0)
    for sc in (moving, Scenario.paper()):
        plots.fig2_trajectory(tmp_path, sc, summary)
        gids = [{ln.get_gid() for ln in ax.lines} for ax in drawn.pop().axes]
        assert len(gids) == 2
        marks = plots.flight_marks(sc)
        assert marks == ((12, 25, 38) if sc.moving else ())
        for g in gids:
            assert ("route 0" in g) == sc.moving and "route 1" not in g
            assert {f"users at {s}" for s in marks} | {f"trajectory 0 at {s}" for s in marks} <= g
            assert sc.moving or not any("at" in (x or "").split() for x in g)
