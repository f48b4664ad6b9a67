"""Nothing from results/ is published unchecked (issue 42, section 2): on a temporary copy of an archived study,
every kind of damage (random bytes, truncation, an edited number, NaN, lower > upper, a folder in a file's place)
is refused by `report`, by the tables' renderers and by `docs`, naming the file in one line, never tabled as
fewer seeds; a value outside [random - tolerance, upper + tolerance] is refused even with its digest written
again; a count of seeds other than the plan's is refused unless accepted, and then the table says so."""

import json
import math
import random
import shutil
from pathlib import Path

import pytest
from helpers import fake_run
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uavbs_marl import archive, docs, report
from uavbs_marl.reporting import archives, runs
from uavbs_marl.reporting.sections import ACCEPTED_NOTE, Context, Source, goal_headline

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "results" / "goal"
RUNS = [f"paper_n2__dqn__goal__s{s}" for s in range(3)]  # one learner on the exact (N = 2) config: a fast bracket


def _copy(dest: Path) -> Path:
    """The archived study's marker and one learner's three seeds on paper_n2, digests and all."""
    dest.mkdir(parents=True)
    shutil.copy(STUDY / archives.MARKER, dest / archives.MARKER)
    for name in RUNS:
        shutil.copytree(STUDY / name, dest / name)
    return dest


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    return _copy(tmp_path_factory.mktemp("archive") / "goal")


def _fresh(tmp: Path, pristine: Path) -> Path:
    copy = tmp / "goal"
    shutil.copytree(pristine, copy)
    return copy


def _refused(copy: Path, file: Path, says: str, capsys) -> None:
    """report, the goal table's renderer and docs all refuse the copy, naming `file` in one line."""
    assert report.main([str(copy)]) == 2
    captured = capsys.readouterr()
    assert not captured.out and len(captured.err.strip().splitlines()) == 1, captured.err
    assert str(file) in captured.err and says in captured.err and "skipped" not in captured.err, captured.err
    with pytest.raises(runs.SourceError, match=says) as err:
        goal_headline([Source(copy, 3)], Context(draw=False))
    assert str(file) in str(err.value)
    assert docs.main(["--goal", str(copy), "--check"]) == 2  # nothing written; the pages are the repository's
    err = capsys.readouterr().err
    assert err.startswith("error: ") and len(err.strip().splitlines()) == 1 and str(file) in err, err


def test_the_copy_is_tabled_as_archived(tmp_path, pristine, capsys):
    copy = _fresh(tmp_path, pristine)
    assert report.main([str(copy)]) == 0
    table = goal_headline([Source(copy, 3)], Context(draw=False))
    assert "| paper_n2 | 2 | exact |" in table and "of 3 seeds" not in table and ACCEPTED_NOTE not in table


def _hurt(path: Path, kind: str, rnd: random.Random) -> None:
    data = path.read_bytes()
    if kind == "random bytes":
        path.write_bytes(rnd.randbytes(rnd.randrange(1, 400)))
    elif kind == "truncated":
        path.write_bytes(data[: rnd.randrange(len(data) - 1)])
    elif kind == "a folder":
        path.unlink()
        path.mkdir()
    else:
        summary = json.loads(data)
        learner = next(iter(summary["learners"].values()))
        if kind == "edited number":
            learner["mean_sum_rate"] *= 1 + rnd.choice([-1, 1]) * rnd.uniform(1e-4, 1e-2)
        elif kind == "NaN":
            learner[rnd.choice(["mean_sum_rate", "episodes", "wall_time_s"])] = math.nan
        elif kind == "lower > upper":
            summary["reference"]["lower"] = 2 * summary["reference"]["upper"]
        elif kind == "above the upper bound":
            learner["mean_sum_rate"] = 99.0
        path.write_text(json.dumps(summary, indent=1))


KINDS = ["random bytes", "truncated", "a folder", "edited number", "NaN", "lower > upper", "above the upper bound"]
# what is said once the digest has been written again over the damage (a hand that re-digests): the file's own check
SAYS = {"random bytes": "not JSON", "truncated": "not JSON", "a folder": "not in the archive's digest",
        "NaN": "is not", "lower > upper": "lower", "above the upper bound": "outside"}


@settings(max_examples=14, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(st.sampled_from(KINDS), st.sampled_from(RUNS), st.booleans(), st.integers(0, 2**16))
def test_every_damaged_archive_is_refused_naming_the_file(tmp_path_factory, pristine, capsys, kind, run, redigest,
                                                           seed):
    copy = _fresh(tmp_path_factory.mktemp("hurt"), pristine)
    file = copy / run / "summary.json"
    _hurt(file, kind, random.Random(seed))
    if redigest and kind in SAYS:  # the digest written again over the damage: the summary's own checks refuse it
        archives.record_digests(copy, replace=True)
        _refused(copy, file, SAYS[kind], capsys)
    else:  # a hand edit: the digest that `archive` wrote does not match
        _refused(copy, file, "digest", capsys)


def test_a_config_edited_by_hand_is_found_by_its_digest(tmp_path, pristine, capsys):
    copy = _fresh(tmp_path, pristine)
    config = copy / RUNS[1] / "config.toml"
    config.write_text(config.read_text() + "\n# a comment\n")
    _refused(copy, config, "digest", capsys)
    (copy / RUNS[1] / archives.DIGESTS).unlink()  # no digest at all: refused too, named
    _refused(copy, copy / RUNS[1] / archives.DIGESTS, "missing", capsys)


def test_a_value_just_inside_the_bracket_passes_and_just_above_the_upper_bound_is_refused(tmp_path, pristine, capsys):
    copy = _fresh(tmp_path, pristine)
    file = copy / RUNS[0] / "summary.json"
    summary = json.loads(file.read_text())
    upper = summary["reference"]["upper"]
    learner = next(iter(summary["learners"].values()))
    learner["mean_sum_rate"] = upper * (1 + runs.ABOVE_UPPER / 2)  # the rounding of floats: accepted
    file.write_text(json.dumps(summary))
    archives.record_digests(copy, replace=True)
    assert report.main([str(copy)]) == 0
    capsys.readouterr()
    learner["mean_sum_rate"] = upper * (1 + 1e-4)  # above what any flight set can have
    file.write_text(json.dumps(summary))
    archives.record_digests(copy, replace=True)
    _refused(copy, file, "outside", capsys)
    learner["mean_sum_rate"] = 0.0  # a policy that serves no one: worse than random moves, but possible
    file.write_text(json.dumps(summary))
    archives.record_digests(copy, replace=True)
    assert report.main([str(copy)]) == 0
    capsys.readouterr()
    learner["mean_sum_rate"] = -1e-3  # a negative sum of rates
    file.write_text(json.dumps(summary))
    archives.record_digests(copy, replace=True)
    _refused(copy, file, "mean_sum_rate = -0.001 is not a number >= 0", capsys)


def test_a_seed_fewer_than_the_plan_is_refused_unless_accepted_and_then_the_table_says_so(tmp_path, pristine, capsys):
    copy = _fresh(tmp_path, pristine)
    shutil.rmtree(copy / RUNS[2])
    with pytest.raises(runs.SourceError, match="has 2 seeds where its study's plan has 3"):
        goal_headline([Source(copy, 3)], Context(draw=False))
    assert docs.main(["--goal", str(copy), "--check"]) == 2
    err = capsys.readouterr().err
    assert "2 seeds" in err and "--accept-seeds" in err and len(err.strip().splitlines()) == 1
    table = goal_headline([Source(copy, 3)], Context(draw=False, accept_seeds=True))
    assert ACCEPTED_NOTE in table and "2 of 3 seeds" in table
    assert docs.main(["--goal", str(copy), "--check", "--accept-seeds"]) == 1  # published, marked (stale pages)


def test_archive_writes_the_digests_report_checks_them_and_write_digests_records_an_old_archive(tmp_path, capsys):
    src, dest = tmp_path / "runs", tmp_path / "results" / "study"
    for seed in (0, 1):
        fake_run(src / f"small__tabular__base__s{seed}", seed=seed)
    archive.archive(src, dest)
    assert report.main([str(dest)]) == 0
    capsys.readouterr()
    summary = dest / "small__tabular__base__s0" / "summary.json"
    summary.write_text(summary.read_text().replace("0.79", "0.80"))  # a hand edit of a plausible number
    assert report.main([str(dest)]) == 2
    err = capsys.readouterr().err
    assert str(summary) in err and "digest" in err
    with pytest.raises(archives.ArchiveError, match="changed since"):  # recording it needs --replace
        archives.record_digests(dest)
    for digest in dest.rglob(archives.DIGESTS):  # an archive written before digests: recorded as it is
        digest.unlink()
    assert archive.main(["--write-digests", str(dest)]) == 0
    assert report.main([str(dest)]) == 0


def test_every_archive_of_results_is_in_the_manifest_and_the_manifest_names_only_archives(tmp_path):
    from uavbs_marl.cli.docs import FROM_MANIFEST
    from uavbs_marl.reporting import manifest
    from uavbs_marl.validation import ConfigError

    listed = manifest.load(ROOT / "results", FROM_MANIFEST)
    folders = sorted(p.parent.name for p in (ROOT / "results").glob(f"*/{archives.MARKER}"))
    assert sorted(a.folder.name for a in listed) == folders
    results = tmp_path / "results"
    results.mkdir()
    shutil.copy(ROOT / "results" / manifest.INDEX, results / manifest.INDEX)
    with pytest.raises(ConfigError, match="not an archive"):  # a listed folder that is gone
        manifest.load(results, FROM_MANIFEST)
