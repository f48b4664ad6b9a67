"""Configuration: every bad value is refused with a message naming field, value and what is allowed."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from uavbs_marl import ConfigError, Scenario
from uavbs_marl.agents.dqn import DQNConfig
from uavbs_marl.agents.tabular import TabularConfig
from uavbs_marl.config import EnvConfig, ExperimentConfig, TrainConfig, config_from_dict, load_config

PAPER_TOML = Path(__file__).resolve().parents[1] / "configs" / "paper_n1.toml"

# (case id, source, field, value as the message shows it, words of what is allowed)
# source: TOML text (written to a file and read with load_config), a dict for config_from_dict, or
# ("scenario", dict) for Scenario.from_dict.
INVALID = [
    # sizes
    ("width zero", "[scenario]\nwidth = 0", "scenario.width", "0", "integer in [2, 4096]"),
    ("width negative", "[scenario]\nwidth = -15", "scenario.width", "-15", "integer in [2, 4096]"),
    ("width float", "[scenario]\nwidth = 15.0", "scenario.width", "15.0", "must be an integer"),
    ("width string", '[scenario]\nwidth = "15"', "scenario.width", "'15'", "must be an integer"),
    ("width bool", "[scenario]\nwidth = true", "scenario.width", "True", "must be an integer"),
    ("height too big", "[scenario]\nheight = 5000", "scenario.height", "5000", "[2, 4096]"),
    ("cell_size zero", "[scenario]\ncell_size = 0.0", "scenario.cell_size", "0.0", "[0.001, 100000.0]"),
    ("altitude negative", "[scenario]\naltitude = -20.0", "scenario.altitude", "-20.0", "[0.1, 100000.0]"),
    # users
    ("user outside x", "[scenario]\nusers = [[5, 12], [16, 8]]", "scenario.users[1]", "[16.0, 8.0]",
     "must lie on the map: 0 <= x <= 15"),
    ("user outside y", "[scenario]\nusers = [[5, -0.5]]", "scenario.users[0]", "[5.0, -0.5]", "0 <= y <= 15"),
    ("user row of 3", "[scenario]\nusers = [[5, 12, 0]]", "scenario.users[0]", "[5, 12, 0]",
     "list of 2 numbers [x, y]"),
    ("user row of 1", "[scenario]\nusers = [[5, 12], [3]]", "scenario.users[1]", "[3]", "list of 2 numbers"),
    ("no users", "[scenario]\nusers = []", "scenario.users", "[]", "at least one user"),
    ("users not a list", "[scenario]\nusers = 5", "scenario.users", "5", "list of [x, y] rows"),
    ("user nan", "[scenario]\nusers = [[nan, 1.0]]", "scenario.users[0]", "[nan, 1.0]", "2 finite numbers"),
    # landing / start
    ("landing outside", "[scenario]\nlanding = [[15, 0]]", "scenario.landing[0]", "[15, 0]",
     "cell of the grid: 0 <= x < 15"),
    ("landing negative", "[scenario]\nlanding = [[0, -1]]", "scenario.landing[0]", "[0, -1]", "0 <= y < 15"),
    ("landing in obstacle", "[scenario]\nlanding = [[9, 3]]", "scenario.landing[0]", "[9, 3]",
     "must not lie inside an obstacle"),
    ("two UAVs one cell", "[scenario]\nlanding = [[0, 0], [0, 0]]", "scenario.landing[1]", "[0, 0]",
     "must differ from the other UAVs' landing cells"),
    ("landing fraction", "[scenario]\nlanding = [[0.5, 0]]", "scenario.landing[0]", "[0.5, 0]", "integer cell"),
    ("no landing", "[scenario]\nlanding = []", "scenario.landing", "[]", "at least one cell"),
    ("landing walled in", "[scenario]\nlanding = [[0, 0]]\nobstacles = [[1, 0, 2, 1, 20], [0, 1, 1, 2, 20]]",
     "scenario.landing[0]", "[0, 0]", "free neighbouring cell"),
    # obstacles
    ("obstacle outside", "[scenario]\nobstacles = [[14, 3, 16, 7, 20]]", "scenario.obstacles[0]",
     "[14.0, 3.0, 16.0, 7.0, 20.0]", "footprint must lie on the map with x0 < x1"),
    ("obstacle x0 > x1", "[scenario]\nobstacles = [[11, 3, 9, 7, 20]]", "scenario.obstacles[0]",
     "[11.0, 3.0, 9.0, 7.0, 20.0]", "x0 < x1"),
    ("obstacle x0 == x1", "[scenario]\nobstacles = [[9, 3, 9, 7, 20]]", "scenario.obstacles[0]",
     "[9.0, 3.0, 9.0, 7.0, 20.0]", "x0 < x1"),
    ("obstacle y0 > y1", "[scenario]\nobstacles = [[9, 7, 11, 3, 20]]", "scenario.obstacles[0]",
     "[9.0, 7.0, 11.0, 3.0, 20.0]", "y0 < y1"),
    ("obstacle height 0", "[scenario]\nobstacles = [[9, 3, 11, 7, 0]]", "scenario.obstacles[0]",
     "[9.0, 3.0, 11.0, 7.0, 0.0]", "height must be > 0"),
    ("obstacle height < 0", "[scenario]\nobstacles = [[9, 3, 11, 7, -5]]", "scenario.obstacles[0]",
     "-5.0", "height must be > 0"),
    ("obstacle row of 4", "[scenario]\nobstacles = [[9, 3, 11, 7]]", "scenario.obstacles[0]", "[9, 3, 11, 7]",
     "5 numbers [x0, y0, x1, y1, height]"),
    # flight time
    ("T zero", "[scenario]\nflight_time = 0", "scenario.flight_time", "0", "even integer in [2, 1000000]"),
    ("T one", "[scenario]\nflight_time = 1", "scenario.flight_time", "1", "even integer in [2, 1000000]"),
    ("T odd", "[scenario]\nflight_time = 51", "scenario.flight_time", "51", "even integer in [2, 1000000]"),
    ("T float", "[scenario]\nflight_time = 50.0", "scenario.flight_time", "50.0", "must be an even integer"),
    # non-finite numbers
    ("snr nan", "[scenario]\nsnr_db = nan", "scenario.snr_db", "nan", "finite number in [-200.0, 300.0]"),
    ("altitude inf", "[scenario]\naltitude = inf", "scenario.altitude", "inf", "finite number in [0.1, 100000.0]"),
    ("penalty -inf", "[scenario]\nsafety_penalty = -inf", "scenario.safety_penalty", "-inf",
     "finite number in [0.0, 1000000.0]"),
    ("alpha nan", "[tabular]\nalpha = nan", "tabular.alpha", "nan", "finite number in (0.0, 1.0]"),
    ("lr inf", "[dqn]\nlr_start = inf", "dqn.lr_start", "inf", "finite number in (0.0, 1.0]"),
    # radio
    ("beta zero", "[scenario]\nshadow_attenuation = 0.0", "scenario.shadow_attenuation", "0.0", "(0.0, 1.0]"),
    ("beta above 1", "[scenario]\nshadow_attenuation = 1.5", "scenario.shadow_attenuation", "1.5", "(0.0, 1.0]"),
    ("sigma negative", "[scenario]\nrayleigh_scale = -1.0", "scenario.rayleigh_scale", "-1.0", "[0.0, 100.0]"),
    ("pathloss negative", "[scenario]\npathloss_exponent = -2.0", "scenario.pathloss_exponent", "-2.0",
     "[0.0, 10.0]"),
    ("penalty negative", "[scenario]\nboundary_penalty = -1.0", "scenario.boundary_penalty", "-1.0",
     "[0.0, 1000000.0]"),
    ("snr bool", "[scenario]\nsnr_db = true", "scenario.snr_db", "True", "finite number"),
    ("fading yes", '[scenario]\nfading = "yes"', "scenario.fading", "'yes'", "true or false"),
    ("fading 1", "[scenario]\nfading = 1", "scenario.fading", "1", "true or false"),
    ("name number", "[scenario]\nname = 3", "scenario.name", "3", "must be a string"),
    # numbers too large to convert (int64, float64) or to compute with
    ("landing 1e300", "[scenario]\nlanding = [[1e300, 0]]", "scenario.landing[0]", "[1e+300, 0]", "magnitude <= 1e+06"),
    ("landing 10**30", "[scenario]\nlanding = [[1000000000000000000000000000000, 0]]", "scenario.landing[0]",
     "[1000000000000000000000000000000, 0]", "magnitude <= 1e+06"),
    ("user 10**400", {"scenario": {"users": [[10**400, 1.0]]}}, "scenario.users[0]", "[1000000000", "2 finite numbers"),
    ("obstacle height 1e300", "[scenario]\nobstacles = [[9, 3, 11, 7, 1e300]]", "scenario.obstacles[0]",
     "1e+300", "magnitude <= 1e+06"),
    ("altitude 1e300", "[scenario]\naltitude = 1e300", "scenario.altitude", "1e+300", "[0.1, 100000.0]"),
    ("altitude 10**30", "[scenario]\naltitude = 1000000000000000000000000000000", "scenario.altitude",
     "1000000000000000000000000000000", "[0.1, 100000.0]"),
    ("snr 10**400", {"scenario": {"snr_db": 10**400}}, "scenario.snr_db", "1000000000", "finite number"),
    ("alpha 10**400", {"tabular": {"alpha": 10**400}}, "tabular.alpha", "1000000000", "finite number in (0.0, 1.0]"),
    ("cell_size 1e-300", "[scenario]\ncell_size = 1e-300", "scenario.cell_size", "1e-300", "[0.001, 100000.0]"),
    ("width 10**30", "[scenario]\nwidth = 1000000000000000000000000000000", "scenario.width",
     "1000000000000000000000000000000", "integer in [2, 4096]"),
    ("seed 10**30", "[train]\nseed = 1000000000000000000000000000000", "train.seed", "1000000000000000000000000000000",
     "integer in [0, "),
    ("replay 10**30", "[dqn]\nreplay_size = 1000000000000000000000000000000", "dqn.replay_size",
     "1000000000000000000000000000000", "integer in [1, 100000000]"),
    ("q_init 1e300", "[tabular]\nq_init = 1e300", "tabular.q_init", "1e+300", "[-1000000000.0, 1000000000.0]"),
    # counts and lengths
    ("too many users", {"scenario": {"users": np.ones((4097, 2))}}, "scenario.users", "<4097 rows>", "at most 4096"),
    ("too many obstacles", {"scenario": {"obstacles": np.tile([[1.0, 1.0, 2.0, 2.0, 5.0]], (4097, 1))}},
     "scenario.obstacles", "<4097 rows>", "at most 4096 rows"),
    ("too many landing cells", {"scenario": {"landing": [[i, 0] for i in range(15)] * 5}}, "scenario.landing",
     "<75 rows>", "at most 64 rows"),
    ("name too long", {"scenario": {"name": "x" * 201}}, "scenario.name", "xxxx", "at most 200 characters"),
    ("name with NUL", {"scenario": {"name": "a\x00b"}}, "scenario.name", "'a\\x00b'", "without control characters"),
    ("dqn hidden huge", "[dqn]\nhidden = 100000", "dqn.hidden", "100000", "integer in [1, 4096]"),
    ("dqn n_envs huge", "[dqn]\nn_envs = 1000000", "dqn.n_envs", "1000000", "integer in [1, 65536]"),
    ("T huge", "[scenario]\nflight_time = 2000000", "scenario.flight_time", "2000000", "even integer in [2, 1000000]"),
    # tables given as something else
    ("env a list", "env = [1, 2]", "env", "[1, 2]", "must be a table"),
    ("env an empty list", "env = []", "env", "[]", "must be a table"),
    ("train a number", "train = 5", "train", "5", "must be a table"),
    ("scenario a number", "scenario = 3", "scenario", "3", "must be a table"),
    ("tabular a string", 'tabular = "fast"', "tabular", "'fast'", "must be a table"),
    ("dqn a bool", "dqn = true", "dqn", "True", "must be a table"),
    ("top level a list", ([1, 2],), "configuration", "[1, 2]", "must be a table"),
    # unknown keys and sections
    ("unknown scenario key", "[scenario]\nwidht = 15", "scenario.widht", "15", "unknown key; allowed keys: width"),
    ("unknown env key", "[env]\nn_uav = 2", "env.n_uav", "2", "unknown key; allowed keys: n_uavs"),
    ("unknown train key", "[train]\nepisode = 5", "train.episode", "5", "unknown key; allowed keys: agent"),
    ("unknown tabular key", "[tabular]\nlearning_rate = 0.3", "tabular.learning_rate", "0.3",
     "unknown key; allowed keys: episodes, alpha"),
    ("unknown dqn key", "[dqn]\nlayers = 2", "dqn.layers", "2", "unknown key; allowed keys: episodes, hidden"),
    ("unknown section", "[sac]\nclip = 0.2", "sac", "{'clip': 0.2}", "unknown key; allowed keys: scenario, env"),
    ("scenario not a table", 'scenario = "paper"', "scenario", "'paper'", "must be a table"),
    # unknown modes
    ("association nearest", '[env]\nassociation = "nearest"', "env.association", "'nearest'",
     "one of 'max_snr', 'all'"),
    ("reward_sharing mine", '[env]\nreward_sharing = "mine"', "env.reward_sharing", "'mine'",
     "one of 'team', 'own'"),
    ("agent sac", '[train]\nagent = "sac"', "train.agent", "'sac'", "one of 'tabular', 'dqn', 'vdn', 'qmix', 'ippo', 'mappo', 'bc', 'dagger', 'both'"),
    ("device tpu", '[train]\ndevice = "tpu"', "train.device", "'tpu'", "one of 'cpu', 'cuda', 'auto'"),
    ("observe_others string", '[env]\nobserve_others = "no"', "env.observe_others", "'no'", "true or false"),
    # learner hyperparameters
    ("tabular alpha 0", "[tabular]\nalpha = 0.0", "tabular.alpha", "0.0", "(0.0, 1.0]"),
    ("tabular alpha negative", "[tabular]\nalpha = -0.3", "tabular.alpha", "-0.3", "(0.0, 1.0]"),
    ("tabular alpha > 1", "[tabular]\nalpha = 1.5", "tabular.alpha", "1.5", "(0.0, 1.0]"),
    ("tabular gamma > 1", "[tabular]\ngamma = 1.01", "tabular.gamma", "1.01", "[0.0, 1.0]"),
    ("dqn gamma > 1", "[dqn]\ngamma = 2.0", "dqn.gamma", "2.0", "[0.0, 1.0]"),
    ("dqn gamma < 0", "[dqn]\ngamma = -0.5", "dqn.gamma", "-0.5", "[0.0, 1.0]"),
    ("tabular episodes 0", "[tabular]\nepisodes = 0", "tabular.episodes", "0", "integer in [1, 1000000000]"),
    ("dqn episodes 0", "[dqn]\nepisodes = 0", "dqn.episodes", "0", "integer in [1, 1000000000]"),
    ("train episodes 0", "[train]\nepisodes = 0", "train.episodes", "0", "integer in [1, 1000000000]"),
    ("train episodes float", "[train]\nepisodes = 1e5", "train.episodes", "100000.0", "must be an integer"),
    ("dqn hidden 0", "[dqn]\nhidden = 0", "dqn.hidden", "0", "integer in [1, 4096]"),
    ("dqn batch 0", "[dqn]\nbatch_size = 0", "dqn.batch_size", "0", "integer in [1, 65536]"),
    ("train seed negative", "[train]\nseed = -1", "train.seed", "-1", "integer in [0, "),
    # env
    ("n_uavs 0", "[env]\nn_uavs = 0", "env.n_uavs", "0", "integer in [1, 64]"),
    ("n_uavs 65", "[env]\nn_uavs = 65", "env.n_uavs", "65", "integer in [1, 64]"),
    # dict sources (values TOML cannot express)
    ("dict seed None", {"train": {"seed": None}}, "train.seed", "None", "integer in [0, "),
    ("dict alpha None", {"tabular": {"alpha": None}}, "tabular.alpha", "None", "finite number in (0.0, 1.0]"),
    ("dict width numpy float", {"scenario": {"width": np.float64(15.0)}}, "scenario.width", "15.0",
     "must be an integer"),
    ("dict users numpy 3 cols", {"scenario": {"users": np.zeros((2, 3))}}, "scenario.users[0]",
     "[0.0, 0.0, 0.0]", "list of 2 numbers"),
    ("Scenario.from_dict unknown", ("scenario", {"users": [[1, 1]], "uavs": 2}), "scenario.uavs", "2",
     "unknown key; allowed keys:"),
    ("Scenario.from_dict T odd", ("scenario", {"flight_time": 7}), "scenario.flight_time", "7", "even integer"),
]


@pytest.mark.parametrize("case, source, field, value, allowed", INVALID, ids=[c[0] for c in INVALID])
def test_invalid_config_is_refused(tmp_path, case, source, field, value, allowed):
    with pytest.raises(ConfigError) as info:
        if isinstance(source, str):
            path = tmp_path / "bad.toml"
            path.write_text(source + "\n")
            load_config(path)
        elif isinstance(source, tuple) and len(source) == 1:
            config_from_dict(source[0])
        elif isinstance(source, tuple):
            Scenario.from_dict(source[1])
        else:
            config_from_dict(source)
    err = info.value
    msg = str(err)
    assert err.field == field, msg
    assert msg.startswith(f"{field} = "), msg  # the field, named first
    assert msg.endswith(err.allowed) and allowed in err.allowed, msg  # what is allowed, last
    assert value in msg[len(field) + 3 : len(msg) - len(err.allowed)], msg  # the value, in between


def test_enough_invalid_cases():
    assert len(INVALID) >= 25
    assert len({c[0] for c in INVALID}) == len(INVALID)


def test_scenario_section_renamed_in_messages():
    with pytest.raises(ConfigError) as info:
        Scenario.from_dict({"width": 1}, section="world")
    assert info.value.field == "world.width"


def test_file_errors(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario\nwidth = 3")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)
    with pytest.raises(ConfigError, match="not valid TOML"):
        Scenario.load(bad)
    none = tmp_path / "none.toml"
    none.write_text("[env]\nn_uavs = 2\n")
    with pytest.raises(ConfigError, match=r"has no \[scenario\] table"):
        Scenario.load(none)


def test_file_encoding_errors(tmp_path):
    good = tmp_path / "good.toml"
    good.write_text('[train]\nseed = 7\n[scenario]\nname = "café"\n', encoding="utf-8")
    # a UTF-8 byte-order mark (Windows editors write one) is accepted: the same text
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf" + good.read_bytes())
    assert load_config(bom) == load_config(good)
    assert load_config(good).scenario.name == "café"
    latin1 = tmp_path / "latin1.toml"
    latin1.write_bytes('[train]\nseed = 7\n[scenario]\nname = "café"\n'.encode("latin-1"))
    with pytest.raises(ConfigError, match=r"is not UTF-8 text \(byte 0xe9 at line 4\); save it as UTF-8"):
        load_config(latin1)
    with pytest.raises(ConfigError, match="is not UTF-8"):
        Scenario.load(latin1)


def test_path_errors(tmp_path):
    from uavbs_marl.envs import uavbs_v0

    with pytest.raises(ConfigError, match="is a directory; give the path of a TOML file"):
        load_config(tmp_path)
    with pytest.raises(ConfigError, match="is a directory"):
        Scenario.load(tmp_path)
    with pytest.raises(ConfigError, match="is a directory"):  # the env faces read through Scenario.load
        uavbs_v0.parallel_env(scenario=tmp_path)
    with pytest.raises(ConfigError, match="is not a regular file"):
        load_config("/dev/zero")  # would never end
    with pytest.raises(ConfigError, match="cannot be read"):
        load_config(str(tmp_path / "a\0b.toml"))
    big = tmp_path / "big.toml"
    with big.open("wb") as fh:  # sparse: no disk used
        fh.truncate(17 * 2**20)
    with pytest.raises(ConfigError, match="larger than 16 MiB"):
        load_config(big)
    deep = tmp_path / "deep.toml"
    deep.write_text("x = " + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(ConfigError, match="RecursionError"):
        load_config(deep)
    digits = tmp_path / "digits.toml"
    digits.write_text("[train]\nseed = " + "1" * 5000 + "\n")
    with pytest.raises(ConfigError, match="4300 digits"):
        load_config(digits)


# ---------------------------------------------------------------------- good configurations
def test_defaults_are_the_paper():
    cfg = load_config(None)
    assert cfg.scenario == Scenario.paper()
    assert cfg.env == EnvConfig() and cfg.train == TrainConfig()
    assert cfg.tabular == TabularConfig() and cfg.dqn == DQNConfig()
    assert (cfg.tabular.alpha, cfg.tabular.gamma, cfg.tabular.episodes, cfg.tabular.epsilon_decay) == (
        0.3, 0.99, 800_000, 14.0)
    assert (cfg.dqn.hidden, cfg.dqn.episodes, cfg.dqn.lr_start, cfg.dqn.lr_end, cfg.dqn.lr_decay) == (
        100, 27_000, 0.005, 0.00005, 5.0)


def test_paper_config_file_equals_defaults():
    cfg = load_config(PAPER_TOML)
    assert cfg == load_config(None)
    # The file spells out all five tables: every scenario key, every env/train/tabular key that has a
    # value (None defaults cannot be written in TOML), and in [dqn] the numbers the paper gives (the
    # rest of DQNConfig is not in the paper and stays at the code's defaults).
    import tomllib

    data = tomllib.loads(PAPER_TOML.read_text())
    assert set(data) == {"scenario", "env", "train", "tabular", "dqn"}
    assert set(data["scenario"]) == set(Scenario.paper().to_dict())
    for section, cls in (("env", EnvConfig), ("train", TrainConfig), ("tabular", TabularConfig)):
        with_value = {f.name for f in dataclasses.fields(cls) if f.default is not None}
        assert set(data[section]) == with_value, section
    assert data["dqn"] == {"episodes": 27_000, "hidden": 100, "gamma": 0.99, "epsilon_decay": 14.0,
                           "lr_start": 0.005, "lr_end": 0.00005, "lr_decay": 5.0}
    assert (data["tabular"]["episodes"], data["tabular"]["alpha"]) == (800_000, 0.3)


def test_good_config_round_trip(tmp_path):
    text = """
[scenario]
width = 12
height = 10
users = [[1.25, 9.0], [11.0, 0.5], [6.0, 6.0]]
obstacles = [[3, 3, 5, 6, 20.0], [8, 1, 9, 4, 7.5]]
landing = [[0, 0], [11, 9]]
snr_db = 19.75
flight_time = 36
fading = false
name = "custom"
[env]
association = "all"
reward_sharing = "own"
observe_others = true
[train]
agent = "dqn"
episodes = 1234
seed = 99
device = "auto"
[tabular]
alpha = 0.5
q_init = 10.0
[dqn]
hidden = 64
lr_end = 1e-6
share_parameters = true
"""
    first = tmp_path / "a.toml"
    first.write_text(text)
    cfg = load_config(first)
    assert cfg.scenario.n_uavs == 2 and cfg.env.association == "all" and cfg.tabular.q_init == 10.0
    second = tmp_path / "b.toml"
    cfg.save(second)
    again = load_config(second)
    assert again == cfg
    assert again.to_dict() == cfg.to_dict()
    third = tmp_path / "c.toml"
    again.save(third)
    assert third.read_text() == second.read_text()


def test_resolved_config_written_and_read_back(tmp_path):
    cfg = config_from_dict({"env": {"n_uavs": 3}})
    resolved = cfg.resolved_scenario()
    assert resolved.landing.tolist() == [[0, 0], [0, 1], [1, 0]]
    # what a run directory holds: the config with the resolved scenario written out in full
    written = ExperimentConfig(resolved, cfg.env, cfg.train, cfg.learners)
    path = tmp_path / "resolved.toml"
    written.save(path)
    back = load_config(path)
    assert back.scenario == resolved
    assert back.resolved_scenario() == resolved  # applying n_uavs = 3 again changes nothing
    assert back == written


def test_scenario_load_reads_whole_experiment_file(tmp_path):
    sc = Scenario.load(PAPER_TOML)
    assert sc == Scenario.paper()
    path = tmp_path / "exp.toml"
    path.write_text('[env]\nn_uavs = 2\n[scenario]\nwidth = 9\nheight = 9\nusers = [[4, 4]]\nobstacles = []\n'
                    '[train]\nagent = "tabular"\n')
    sc = Scenario.load(path)
    assert (sc.width, sc.height, sc.n_users, len(sc.obstacles), sc.n_uavs) == (9, 9, 1, 0, 1)
    assert load_config(path).resolved_scenario().n_uavs == 2


def test_every_shipped_search_space_loads_for_its_learner():
    """configs/spaces/<learner>.toml: every key a setting of that learner that the search may set, every bound a
    valid value of it (tune.load_space's rules), on a multi-UAV config."""
    from uavbs_marl import tune

    root = Path(__file__).resolve().parents[1]
    base = load_config(root / "configs" / "paper_n2.toml").to_dict()
    spaces = sorted((root / "configs" / "spaces").glob("*.toml"))
    assert {p.stem for p in spaces} >= {"dqn", "ippo", "mappo"}
    for path in spaces:
        space = tune.load_space(path, base, path.stem)
        assert space and all(name.startswith(f"{path.stem}.") for name in space), path.name


@pytest.mark.parametrize("doc", [{"scenario": 1, "energy": {}}, {"scenario": "x", "energy": {"budget_j": 400.0}}])
def test_a_scenario_that_is_no_table_beside_an_energy_table_is_refused_with_the_key_named(doc):
    """(test_fuzz found it: the [energy] table was merged into whatever [scenario] was, a TypeError traceback.)"""
    with pytest.raises(ConfigError, match=r"^scenario = .*must be a table"):
        config_from_dict(doc)
