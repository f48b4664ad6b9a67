"""`python -m uavbs_marl.archive`: finished runs' result files kept in the repository, read by the tables as the
runs are, and an archive that grows without losing or silently changing what it holds."""

import json

from helpers import fake_run

from uavbs_marl import archive, report
from uavbs_marl.reporting import archives


def _sweep(root):
    """A sweep folder: two finished runs, one interrupted (config.toml only) and the sweep's log."""
    for seed in (0, 1):
        run = fake_run(root / f"small__tabular__base__s{seed}", seed=seed)
        (run / "tabular.npz").write_bytes(b"a checkpoint")
    broken = root / "small__tabular__base__s2"
    broken.mkdir()
    (broken / "config.toml").write_text((root / "small__tabular__base__s0" / "config.toml").read_text())
    (root / "_sweeps.jsonl").write_text(json.dumps({"argv": [], "runs": 3}) + "\n")
    return root


def test_the_archive_holds_the_tables_files_of_finished_runs_and_the_report_reads_it_as_the_runs(tmp_path):
    src = _sweep(tmp_path / "runs" / "goal")
    dest = tmp_path / "results" / "goal"
    done = archive.archive(src, dest)
    assert done["left_out"] == [src / "small__tabular__base__s2"]
    kept = sorted(str(p.relative_to(dest)) for p in dest.rglob("*") if p.is_file())
    assert kept == [".uavbs-archive", "SHA256SUMS", "_sweeps.jsonl"] + [
        f"small__tabular__base__s{s}/{name}" for s in (0, 1) for name in ("SHA256SUMS", "config.toml", "summary.json")]
    for folder in (dest, dest / "small__tabular__base__s0"):  # each folder's digest: sha256sum's format, checked
        archives.verify(folder)
    assert not (dest / "small__tabular__base__s0" / "metrics.csv").exists()  # what the tables do not read stays
    strip = lambda rows: [{k: v for k, v in r.items() if k != "run_dir"} for r in rows]  # noqa: E731
    assert strip(report.collect(dest)) == strip(report.collect(src))
    assert len(report.collect(dest)) == 2


def test_archiving_again_adds_new_runs_leaves_equal_files_and_refuses_to_change_one_unless_asked(tmp_path):
    src, dest = _sweep(tmp_path / "runs"), tmp_path / "results"
    archive.archive(src, dest)
    fake_run(src / "small__tabular__base__s3", seed=3)
    done = archive.archive(src, dest)
    assert [p.parent.name for p in done["copied"]] == ["small__tabular__base__s3"] * 2
    assert len(done["same"]) == 5

    summary = src / "small__tabular__base__s0" / "summary.json"
    archived = dest / "small__tabular__base__s0" / "summary.json"
    before = archived.read_bytes()
    summary.write_text(summary.read_text().replace("0.79", "0.83"))
    code = archive.main([str(src), str(dest)])
    assert code == 2 and archived.read_bytes() == before  # refused: nothing written
    assert archive.main([str(src), str(dest), "--replace"]) == 0
    assert archived.read_bytes() == summary.read_bytes()


def test_bad_input_is_refused_with_a_message_and_nothing_written(tmp_path, capsys):
    src = _sweep(tmp_path / "runs")
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    empty = tmp_path / "empty"
    empty.mkdir()
    for args, says in (([src, foreign], "did not write"), ([tmp_path / "nowhere", tmp_path / "a"], "not a folder"),
                       ([empty, tmp_path / "b"], "no finished run"), ([src, src / "inside"], "inside SRC"),
                       ([src, foreign / "notes.txt"], "not a folder")):
        assert archive.main([str(a) for a in args]) == 2
        err = capsys.readouterr().err
        assert says in err and "Traceback" not in err
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists() and not (src / "inside").exists()


def test_every_archived_run_in_the_repository_is_a_finished_run_with_a_valid_config():
    """results/ is what the README's tables are rebuilt from: each run in it loads as the trainer wrote it."""
    from pathlib import Path

    from uavbs_marl import rundir
    from uavbs_marl.config import load_config

    root = Path(__file__).resolve().parents[1] / "results"
    folders = [p for p in root.iterdir() if p.is_dir()]
    assert folders and all((f / archive.MARKER).is_file() for f in folders)
    for folder in folders:  # every archived folder matches its digest
        for sub in archives.archived_folders(folder):
            archives.verify(sub)
    runs = sorted(p.parent for p in root.rglob("summary.json"))
    assert runs
    for run in runs:
        assert rundir.status(run) == rundir.FINISHED, run
        cfg = load_config(run / "config.toml")
        summary = json.loads((run / "summary.json").read_text())
        assert (summary["run"]["n_uavs"], summary["run"]["seed"]) == (cfg.scenario.n_uavs, cfg.train.seed), run
