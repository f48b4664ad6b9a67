"""Fuzzing the inputs: random TOML documents, random bytes and random command lines either load or are
refused with a ConfigError (argparse's usage error, SystemExit 2, for the flags), never anything else."""

import contextlib
import dataclasses
import io
import string

import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uavbs_marl import ConfigError, Scenario
from uavbs_marl.agents.dqn import DQNConfig
from uavbs_marl.agents.tabular import TabularConfig
from uavbs_marl.config import EnvConfig, TrainConfig, config_from_dict, load_config, sections

KEYS = {
    "scenario": [f.name for f in dataclasses.fields(Scenario)],
    "env": [f.name for f in dataclasses.fields(EnvConfig)],
    "train": [f.name for f in dataclasses.fields(TrainConfig)],
    "tabular": [f.name for f in dataclasses.fields(TabularConfig)],
    "dqn": [f.name for f in dataclasses.fields(DQNConfig)],
}
ALL_KEYS = sorted({k for keys in KEYS.values() for k in keys})
FUZZ = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow],
                database=None)

# Numbers near the edges: bounds of the rules, huge and tiny magnitudes, non-finite floats.
numbers = st.one_of(
    st.integers(-3, 70), st.integers(), st.sampled_from([0, 1, 2, 15, 50, 4096, 4097, 2**31, 2**63 - 1, 2**63, 10**30]),
    st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, 0.5, 1.0, 1e-300, 1e300, -1e300, 20.0]),
)
scalars = st.one_of(numbers, st.booleans(), st.text(max_size=8),
                    st.sampled_from(["max_snr", "all", "team", "own", "difference", "tabular", "dqn", "both",
                                     "cpu", "cuda", "auto", "huber", "mse", "paper"]))
rows = st.lists(st.lists(numbers, min_size=0, max_size=6), max_size=5)
values = st.one_of(scalars, rows, st.lists(scalars, max_size=4),
                   st.dictionaries(st.text(max_size=4), scalars, max_size=3))
keys = st.one_of(st.sampled_from(ALL_KEYS), st.text(string.ascii_lowercase + "_", min_size=1, max_size=10))
tables = st.dictionaries(keys, values, max_size=6)
documents = st.dictionaries(st.one_of(st.sampled_from(sections()), st.text(min_size=1, max_size=6)),
                            st.one_of(tables, scalars, st.lists(scalars, max_size=3)), max_size=5)


def tomlable(doc) -> bool:
    try:
        tomli_w.dumps(doc)
        return True
    except (TypeError, ValueError):  # mixed-type arrays in old tomli_w, nan in none: not a TOML document
        return False


def loads_or_config_error(fn):
    try:
        fn()
    except ConfigError as err:
        assert str(err)  # a message, with the field first
        assert str(err).startswith(f"{err.field} = ")


@FUZZ
@given(documents)
def test_random_documents(tmp_path_factory, doc):
    loads_or_config_error(lambda: config_from_dict(doc))
    if tomlable(doc):
        path = tmp_path_factory.mktemp("doc") / "c.toml"
        path.write_text(tomli_w.dumps(doc), encoding="utf-8")
        loads_or_config_error(lambda: load_config(path))
        loads_or_config_error(lambda: Scenario.load(path))


@FUZZ
@given(st.dictionaries(st.sampled_from(KEYS["scenario"]), values, max_size=8))
def test_random_scenario_tables(table):
    """Most random documents fail on their first bad key; these reach the scenario's cross-field checks."""
    loads_or_config_error(lambda: Scenario.from_dict(table))


@FUZZ
@given(st.one_of(st.binary(max_size=200),
                 st.builds(lambda head, tail: head + tail, st.sampled_from(
                     [b"\xef\xbb\xbf", b"[scenario]\n", b"[train]\nseed = ", b"x = [[", b"a = 1e", b""]),
                     st.binary(max_size=60))))
def test_random_bytes(tmp_path_factory, raw):
    path = tmp_path_factory.mktemp("bytes") / "c.toml"
    path.write_bytes(raw)
    loads_or_config_error(lambda: load_config(path))


FLAG_VALUES = st.one_of(st.sampled_from(["0", "-1", "1", "2", "3", "65", "200", "16000000", "1e5", "", "nan",
                                         "99999999999999999999999999", "tabular", "dqn", "both", "cpu",
                                         "cuda", "auto", "/", ".", "configs/paper_n1.toml", "configs"]),
                        st.text(max_size=6))
TRAIN_FLAGS = ["--n-uavs", "--config", "--agent", "--episodes", "--seed", "--out", "--device"]


def parses_or_refuses(parse, resolve):
    try:
        args = parse()
    except SystemExit as exc:  # argparse: usage error (2) or --help (0)
        assert exc.code in (0, 2)
        return
    loads_or_config_error(lambda: resolve(args))


@FUZZ
@given(st.lists(st.tuples(st.sampled_from(TRAIN_FLAGS + ["--force", "--quiet", "--bogus"]), FLAG_VALUES),
                max_size=5))
def test_random_train_flags(pairs):
    from uavbs_marl import train

    argv = []
    for flag, value in pairs:
        argv += [flag] if flag in ("--force", "--quiet") else [flag, value]
    with contextlib.redirect_stderr(io.StringIO()):  # argparse's usage messages
        parses_or_refuses(lambda: train.parse_args(argv), train.resolve_config)


@FUZZ
@given(st.sampled_from(["", "--episodes", "--seed"]), FLAG_VALUES, st.sampled_from(["--episodes", "--seed"]),
       FLAG_VALUES)
def test_random_evaluate_flags(tmp_path_factory, f1, v1, f2, v2):
    """The evaluator's flags up to its first real work: the run directory's config and the evaluation's
    memory check (the paper's config in a directory without checkpoints)."""
    from uavbs_marl import evaluate, resources
    from uavbs_marl.config import load_config as load

    run = tmp_path_factory.mktemp("run")
    config_from_dict({}).save(run / "config.toml")
    argv = [str(run)] + ([f1, v1] if f1 else []) + [f2, v2]
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = evaluate.main(argv)
    except SystemExit as exc:
        assert exc.code in (0, 2)
        return
    assert code == 2  # no checkpoint, or a refused value: a message and status 2, never a traceback
    err = err.getvalue()
    assert err.startswith("error: "), err
    loads_or_config_error(lambda: resources.check_evaluation(load(run / "config.toml"), 10))


# ---------------------------------------------------------------- the report, docs and plots over damaged runs
# Two finished run directories (tests/test_hostile.py's fake_run) and random damage to their files: torn, missing,
# empty, junk, JSON of another shape, a folder in a file's place. Whatever the damage, each CLI answers with
# its output or one-line messages, never a traceback; a run left intact is always reported or drawn, a damaged
# one that is not is named.

RUN_DAMAGE = settings(max_examples=12, deadline=None, database=None,
                      suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
damages = st.lists(st.tuples(st.integers(0, 1), st.sampled_from(["config.toml", "summary.json", "metrics.csv",
                                                                 ".uavbs-run"]),
                             st.sampled_from(["torn", "missing", "empty", "junk", "json junk", "a folder"])),
                   max_size=3)


def damaged_runs(root, hurt, seed):
    import random

    from helpers import damage, fake_run

    runs = [fake_run(root / f"small__tabular__base__s{i}", seed=i) for i in range(2)]
    rnd = random.Random(seed)
    for i, name, kind in hurt:
        damage(runs[i] / name, kind, rnd)
    intact = [r for i, r in enumerate(runs) if not any(j == i for j, _, _ in hurt)]
    return runs, intact


def no_traceback(fn):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = fn()
    assert "Traceback" not in err.getvalue(), err.getvalue()
    return code, out.getvalue(), err.getvalue()


@RUN_DAMAGE
@given(damages, st.integers(0, 2**16))
def test_the_report_over_damaged_runs(tmp_path_factory, hurt, seed):
    """A damaged run is refused, named in one line, rather than tabled as fewer runs; one whose summary.json is
    gone is a run not finished (left out); one whose files the tables do not read is reported."""
    from uavbs_marl import report

    root = tmp_path_factory.mktemp("runs")
    runs, intact = damaged_runs(root, hurt, seed)
    code, out, err = no_traceback(lambda: report.main([str(root)]))
    if code == 0:
        reported = {r["run_dir"] for r in report.collect(root)}
        assert set(intact) <= reported
        assert all(r in reported for r in runs if (r / "summary.json").is_file()), err  # none skipped silently
    else:
        assert code == 2 and not out
        assert len(err.strip().splitlines()) == 1 and err.startswith("error: "), err
        assert any(str(r) in err for r in runs if r not in intact) or "no finished runs" in err, err


@pytest.mark.slow
@settings(RUN_DAMAGE, max_examples=6)  # each example draws up to two runs' figures: a second of CPU each
@given(damages, st.integers(0, 2**16))
def test_plots_over_damaged_runs(tmp_path_factory, hurt, seed):
    from uavbs_marl import plots

    runs, intact = damaged_runs(tmp_path_factory.mktemp("runs"), hurt, seed)
    code, out, err = no_traceback(lambda: plots.main([str(r) for r in runs]))
    for r in runs:
        drawn = str(r / "fig2_trajectory.png") in out
        assert drawn or f"error: {r}:" in err
        assert drawn or r not in intact
    assert code == (0 if all(str(r / "fig2_trajectory.png") in out for r in runs) else 2)


@settings(max_examples=5, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(damages, st.integers(0, 2**16))
def test_docs_over_damaged_runs(tmp_path_factory, hurt, seed):
    import shutil

    import pytest

    from uavbs_marl import docs

    tmp = tmp_path_factory.mktemp("docs")
    runs, intact = damaged_runs(tmp / "runs", hurt, seed)
    root, repo = docs.ROOT, tmp / "repo"
    (repo / "docs").mkdir(parents=True)
    pages = {}
    for name, page in docs.PAGES.items():  # copies of the pages: the repository's are never written here
        pages[name] = repo / page.relative_to(root)
        pages[name].parent.mkdir(parents=True, exist_ok=True)  # docs/studies/ too
        if not pages[name].exists():
            shutil.copy(page, pages[name])
    before = {p: p.read_text() for p in pages.values()}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(docs, "ROOT", repo)
        mp.setattr(docs, "PAGES", pages)
        mp.setattr(docs, "paper_map", lambda: None)
        mp.setattr(docs, "street_map", lambda: None)
        code, out, err = no_traceback(lambda: docs.main(["--sweep", str(tmp / "runs")]))
    page, marker = pages["multi-uav"], "<!-- generated:multi-uav -->"
    if code == 2:  # a damaged run is refused in one line naming it; no page is written
        assert {p: p.read_text() for p in pages.values()} == before and err.strip().splitlines()[-1].startswith("error: ")
        assert len(err.strip().splitlines()) == 1 and (any(str(r) in err for r in runs if r not in intact)
                                                       or str(tmp / "runs") in err), err
    else:
        assert code == 0
        after = page.read_text()
        assert before[page].split(marker)[0] == after.split(marker)[0] and f"From `{tmp / 'runs'}`" in after


# ---------------------------------------------------------------- tune's search space files

space_specs = st.dictionaries(st.sampled_from(["uniform", "loguniform", "choice", "normal"]),
                              st.one_of(st.lists(numbers, max_size=3), st.lists(scalars, max_size=3), scalars),
                              min_size=0, max_size=2)
space_docs = st.dictionaries(
    st.one_of(st.sampled_from(["dqn", "tabular", "train", "env", "scenario"]), st.text(max_size=5)),
    st.one_of(st.dictionaries(st.one_of(keys, st.sampled_from(["seed", "agent", "hidden", "lr_start", "batch_size",
                                                                "epsilon_decay", "alpha"])),
                              st.one_of(space_specs, scalars), max_size=3), scalars),
    max_size=3)


@FUZZ
@given(space_docs)
def test_random_search_spaces(tmp_path_factory, doc):
    from uavbs_marl import tune

    if not tomlable(doc):
        return
    path = tmp_path_factory.mktemp("space") / "space.toml"
    path.write_text(tomli_w.dumps(doc), encoding="utf-8")
    base = config_from_dict({}).to_dict()
    try:
        space = tune.load_space(path, base, "dqn")
    except ConfigError as err:
        assert str(err).startswith(f"{err.field} = ") and (err.field.startswith("space") or err.field == str(path)
                                                            or "space" in str(err)), str(err)
        return
    for name, (dist, values) in space.items():  # what loads is a search the trials can run as written
        section, key = name.split(".", 1)
        assert section == "dqn" or section in ("env", "train") and name not in tune.SET_BY_THE_SEARCH
        assert dist in tune.DISTRIBUTIONS and values
        for v in values:
            config_from_dict(tune.apply(base, {name: v}))
