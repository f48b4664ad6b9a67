"""Issue 42, part 1: what the project reads back from its own caches is checked before it is used. A poisoned
reference cache is noticed, said in one line and computed again by every command that reads it (`reference`,
`train`, `report`, `docs --references`), and the README's tables do not change. numba's cache:
tests/test_numba_cache.py."""

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from test_hostile import pages  # noqa: F401 (the fixture: docs writing copies of the pages)

from uavbs_marl import Scenario, docs, reference, report, train
from uavbs_marl.references import bracket as bracket_module
from uavbs_marl.references.bracket import certify

ROOT = Path(__file__).resolve().parents[1]
PAPER_N2 = ROOT / "configs" / "paper_n2.toml"
NOTICE = "reference cache: "


@pytest.fixture
def cache(tmp_path, monkeypatch) -> Path:
    folder = tmp_path / "references"
    monkeypatch.setenv("UAVBS_REFERENCE_CACHE", str(folder))
    return folder


def entry(cache: Path) -> Path:
    (path,) = cache.glob("*.json")
    return path


def poison(path: Path, **values) -> None:
    """The issue's edit: numbers of an entry changed by hand (its flights left as they are)."""
    d = json.loads(path.read_text())
    d.update(values or {"lower": 2.0, "upper": 2.5})
    path.write_text(json.dumps(d))


def noticed(err: str, path: Path) -> None:
    lines = [ln for ln in err.splitlines() if ln.startswith(NOTICE)]
    assert len(lines) == 1 and str(path) in lines[0] and "computing it again" in lines[0], err
    assert "Traceback" not in err


def row_of(text: str, name: str) -> list[str]:
    return next(ln for ln in text.splitlines() if ln.startswith(f"| {name} |")).split(" | ")


def test_a_poisoned_reference_cache_is_noticed_by_reference_train_report_and_docs(cache, tmp_path, capsys, pages):  # noqa: F811
    assert reference.main([str(PAPER_N2), "--json"]) == 0
    true = json.loads(capsys.readouterr().out)
    assert true["lower"] == true["upper"] == pytest.approx(1.4367, abs=5e-5)  # the joint DP: exact
    path = entry(cache)

    poison(path)
    assert reference.main([str(PAPER_N2), "--json"]) == 0
    out = capsys.readouterr()
    noticed(out.err, path)
    assert (json.loads(out.out)["lower"], json.loads(out.out)["upper"]) == (true["lower"], true["upper"])
    assert json.loads(path.read_text())["lower"] == true["lower"]  # the entry is computed again

    poison(path)
    run = tmp_path / "runs" / "run"
    assert train.main(["--config", str(PAPER_N2), "--agent", "tabular", "--episodes", "20", "--out", str(run),
                       "--quiet"]) == 0
    noticed(capsys.readouterr().err, path)
    summary = json.loads((run / "summary.json").read_text())
    assert (summary["reference"]["lower"], summary["reference"]["upper"]) == (true["lower"], true["upper"])
    tabular = summary["learners"]["tabular"]
    assert tabular["reference_lower"] == true["lower"] and tabular["normalised_score"] <= 1.0

    poison(path)
    assert report.main([str(tmp_path / "runs")]) == 0
    out = capsys.readouterr()
    noticed(out.err, path)
    # report's table of references names the bracket it scored against: the true one
    assert f"{true['lower']:.4f}" in out.out and "2.5000" not in out.out and "2.0000" not in out.out

    readme_before = pages["references"].read_text()
    (docs.ROOT / "configs").mkdir()
    shutil.copy(PAPER_N2, docs.ROOT / "configs" / PAPER_N2.name)  # the table of this config alone
    poison(path)
    assert docs.main(["--references"]) == 0
    noticed(capsys.readouterr().err, path)
    readme = pages["references"].read_text()
    section = re.compile(r"<!-- generated:references -->.*?<!-- /generated:references -->", re.S)
    assert section.sub("", readme) == section.sub("", readme_before)  # the rest of the README as it was
    new, committed = row_of(readme, "paper_n2"), row_of(readme_before, "paper_n2")
    assert new == committed  # the true bracket's row, not the poisoned entry's


@pytest.mark.parametrize("n_uavs", [1, 2, 3])
@pytest.mark.parametrize("edit", [
    {"lower": 2.0, "upper": 2.5},          # the issue's
    {"upper": 9.0},                        # an inflated upper end (the lower flights still worth their value)
    {"upper": "wrong"},                    # a string where a number belongs
    {"lower": float("nan")},               # NaN, as json writes it
    {"trajectory": {"uav_0": [[0, 0]]}},   # flights of the wrong shape
    {"multipliers": [[0.0]]},              # a certificate of the wrong shape (N >= 3)
    "lower flights worse",                 # real flights, worth what lower says, but not the solver's
    "random bytes", "cut short", "a folder",
])
def test_every_damaged_entry_is_said_in_one_line_and_computed_again(cache, capsys, n_uavs, edit):
    if isinstance(edit, dict) and "multipliers" in edit and n_uavs < 3:
        pytest.skip("an exact bracket's check is the DP itself: it reads no multipliers")
    sc = Scenario.paper().with_n_uavs(n_uavs)
    true = certify(sc)
    path = entry(cache)
    bracket_module._CHECKED.clear()  # as a new process: every read checked
    assert certify(sc).upper == true.upper and capsys.readouterr().err == ""  # a sound entry passes its check
    bracket_module._CHECKED.clear()
    rng = np.random.default_rng(0)
    if edit == "random bytes":
        path.write_bytes(rng.integers(0, 256, path.stat().st_size, dtype=np.uint8).tobytes())
    elif edit == "cut short":
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    elif edit == "a folder":
        path.unlink()
        path.mkdir()
    elif edit == "lower flights worse":
        circling = {f"uav_{n}": [sc.landing[n].tolist()] * (sc.flight_time + 1) for n in range(n_uavs)}
        poison(path, trajectory=circling)  # every UAV holds at home: feasible, worth less
        d = json.loads(path.read_text())
        bad = bracket_module.Bracket.from_dict(d)
        from uavbs_marl.envs.rollout import flight_policy, rollout  # noqa: PLC0415
        worth = float(rollout(sc.expected, flight_policy(bad.cells), 1, 0, "max_snr", "team", expected=True)
                      .mean_sum_rate[0])
        poison(path, lower=worth, **({"upper": worth} if n_uavs == 1 else {}))
    else:
        poison(path, **edit)
    again = certify(sc)
    err = capsys.readouterr().err
    if edit == "lower flights worse" and n_uavs >= 3:
        # for N >= 3 no solver can say in one pass what the best flights are: real flights, worth what they say,
        # under a certified upper end, are a sound (looser) bracket
        assert err == "" and again.upper == true.upper and again.lower < true.lower
        return
    noticed(err, path)
    assert (again.lower, again.upper) == (true.lower, true.upper)
    np.testing.assert_array_equal(again.cells, true.cells)
    if edit != "a folder":  # a folder in its place is left alone: the next run computes it again
        assert json.loads(path.read_text())["upper"] == true.upper
    assert [p.name for p in cache.iterdir() if p.name != path.name] == []  # no temporary file left behind


def test_a_cache_write_that_fails_leaves_no_temporary_file(cache, monkeypatch):
    sc = Scenario.paper()
    certify(sc)
    (path,) = cache.iterdir()
    path.unlink()

    def interrupted(self, data):
        Path.write_text(self, "half")  # a part written, then the user presses Ctrl-C
        raise KeyboardInterrupt

    monkeypatch.setattr(Path, "write_bytes", interrupted)
    with pytest.raises(KeyboardInterrupt):
        certify(sc)
    monkeypatch.undo()
    assert list(cache.iterdir()) == []
