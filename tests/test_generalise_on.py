"""`python -m uavbs_marl.generalise POLICY --on MAP.toml`: a family's policy flown on a map of its grid, N and T (a
shipped config or a user's own file), scored against that map's reference and drawn beside the optimum's flight;
a map of another shape, a missing file and an existing figure are refused, named, nothing written."""

from pathlib import Path

import pytest

from uavbs_marl import experiment
from uavbs_marl.cli import archive as archive_cli
from uavbs_marl.cli.generalise import fly_on
from uavbs_marl.cli.generalise import main as generalise_main
from uavbs_marl.reporting import archives
from uavbs_marl.validation import ConfigError

OWN_MAP = """
[scenario]
name = "my_street"
width = 15
height = 15
flight_time = 50
users = [[3.0, 11.0], [10.0, 13.0], [13.0, 4.0]]
obstacles = [[6.0, 6.0, 8.0, 9.0, 35.0]]
landing = [[0, 0]]
"""


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    """A family run of dagger, a few rounds (flies; scoring needs no skill)."""
    out = tmp_path_factory.mktemp("on") / "dagger"
    cfg = experiment.resolve("configs/family_uniform_n1.toml", agent="dagger", episodes=8)
    cfg = experiment.resolve({**cfg.to_dict(), "dagger": {"n_envs": 4, "gradient_steps": 2, "batch_size": 32},
                              "env": {**cfg.to_dict()["env"], "map_pool": 4, "map_refresh": 2}}, episodes=8)
    assert experiment.run(cfg, out, quiet=True)
    return out


def test_it_flies_a_shipped_config_and_a_users_own_map_and_draws_both_flights(policy, tmp_path, capsys):
    own = tmp_path / "my_street.toml"
    own.write_text(OWN_MAP)
    fig = tmp_path / "f.png"
    assert generalise_main([str(policy), "--on", "configs/paper_n1.toml", str(own), "--figure", str(fig)]) == 0
    out = capsys.readouterr().out
    assert out.count("normalised score") == 2 and "on paper (configs/paper_n1.toml)" in out and "on my_street" in out
    for name in ("f_paper_n1_dagger.png", "f_my_street_dagger.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    entries = fly_on(policy, [own])
    e = entries[0]
    # the score is the map's normalisation of the flight's value; no flight beats the exact optimum
    assert e["score"] == pytest.approx((e["value"] - e["random"]) / (e["upper"] - e["random"]))
    assert e["exact"] and e["value"] <= e["optimum"] * (1 + 1e-12) and e["of_optimum"] == e["value"] / e["optimum"]
    assert e["cells"].shape == e["optimum_cells"].shape == (51, 1, 2)  # T + 1 cells of each UAV


@pytest.mark.parametrize("config, named", [
    ("configs/paper_n2.toml", "UAVs (N) 2 (the family's: 1)"),
    ("configs/family_city_n2.toml", "grid width 20 (the family's: 15)"),
])
def test_a_map_of_another_shape_is_refused_with_what_differs(policy, tmp_path, capsys, config, named):
    assert generalise_main([str(policy), "--on", config, "--figure", str(tmp_path / "f.png")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --on") and named in err and "Traceback" not in err
    assert not (tmp_path / "f.png").exists()


def test_another_T_a_missing_file_and_an_existing_figure_are_refused(policy, tmp_path, capsys):
    short = tmp_path / "short.toml"
    short.write_text(OWN_MAP.replace("flight_time = 50", "flight_time = 30"))
    assert generalise_main([str(policy), "--on", str(short)]) == 2
    assert "flight time T 30 (the family's: 50)" in capsys.readouterr().err
    assert generalise_main([str(policy), "--on", str(tmp_path / "none.toml")]) == 2
    assert "is not a file" in capsys.readouterr().err
    fig = tmp_path / "mine.png"
    fig.write_bytes(b"not ours")
    assert generalise_main([str(policy), "--on", "configs/paper_n1.toml", "--figure", str(fig)]) == 2
    assert "exists" in capsys.readouterr().err and fig.read_bytes() == b"not ours"
    assert generalise_main([str(tmp_path), "--on", "configs/paper_n1.toml"]) == 2
    assert "no config.toml" in capsys.readouterr().err


def test_an_archived_policy_flies_as_the_run_does_and_a_large_one_is_refused(policy, tmp_path, monkeypatch):
    monkeypatch.setattr(archives, "MAX_CHECKPOINT_BYTES", 1000)
    with pytest.raises(ConfigError, match="dagger.pt.*over the 0 MB"):
        archive_cli.archive(policy.parent, tmp_path / "big", checkpoints=True)
    assert not (tmp_path / "big").exists()
    monkeypatch.undo()
    done = archive_cli.archive(policy.parent, tmp_path / "results", checkpoints=True)
    shipped = tmp_path / "results" / policy.name
    assert shipped / "dagger.pt" in done["copied"]
    assert (shipped / "dagger.pt").stat().st_size < (policy / "dagger.pt").stat().st_size  # the aggregate dropped
    run, archived = (fly_on(p, [Path("configs/paper_n1.toml")])[0] for p in (policy, shipped))
    assert archived["value"] == run["value"] and (archived["cells"] == run["cells"]).all()
