"""Files the project did not write are not replaced (issue 42, part 6): `maps --write-map SEED FILE`,
`maps --figure FILE`, `report --out FILE` and `report --figures DIR` refuse an existing file without the project's
mark unless --force, before any work, and replace one of their own; `tune --out` refuses a folder of the user's."""

import os

import pytest
from helpers import ROOT, fake_run

from uavbs_marl import rundir
from uavbs_marl.cli import maps, report

FAMILY = str(ROOT / "configs" / "family_uniform_n1.toml")


def user_file(path, data=b"my notes, not a map\n"):
    path.write_bytes(data)
    return path.read_bytes()


def one_line(err: str) -> str:
    assert err.startswith("error: ") and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    return err


def test_write_map_refuses_a_users_file_and_replaces_its_own(tmp_path, capsys):
    target = tmp_path / "m7.toml"
    mine = user_file(target)
    assert maps.main([FAMILY, "--write-map", "7", str(target)]) == 2
    err = one_line(capsys.readouterr().err)
    assert "--write-map FILE" in err and "not written by uavbs-marl" in err and "--force" in err
    assert target.read_bytes() == mine and not list(tmp_path.glob("*.tmp*"))
    assert maps.main([FAMILY, "--write-map", "7", str(target), "--force"]) == 0
    capsys.readouterr()
    written = target.read_text()
    assert written.startswith("# written by uavbs-marl: python -m uavbs_marl.maps family_uniform_n1.toml")
    assert rundir.project_wrote(target)
    assert maps.main([FAMILY, "--write-map", "8", str(target)]) == 0  # its own file: replaced without --force
    assert target.read_text() != written


@pytest.mark.parametrize("data", [b"", b"\x89PNG\r\n\x1a\n" + b"\x00" * 64, b"# written by someone else\n",
                                  b"<!-- a page of mine -->\n"])
def test_a_file_without_the_projects_mark_is_the_users(tmp_path, data):
    path = tmp_path / "f"
    path.write_bytes(data)
    assert not rundir.project_wrote(path)
    with pytest.raises(rundir.RunDirError):
        rundir.check_replace(path, "--out")
    assert rundir.check_replace(path, "--out", force=True) == path
    assert rundir.check_replace(tmp_path / "new", "--out") == tmp_path / "new"
    with pytest.raises(rundir.RunDirError) as err:
        rundir.check_replace(tmp_path, "--out", force=True)  # a folder: never replaced
    assert "is a directory" in str(err.value)


def test_a_link_to_a_users_file_is_refused(tmp_path, capsys):
    notes = tmp_path / "notes.txt"
    mine = user_file(notes)
    link = tmp_path / "m.toml"
    os.symlink(notes, link)
    assert maps.main([FAMILY, "--write-map", "1", str(link)]) == 2
    one_line(capsys.readouterr().err)
    assert notes.read_bytes() == mine


def test_figure_refuses_a_users_png_before_drawing_and_replaces_its_own(tmp_path, capsys, monkeypatch):
    target = tmp_path / "maps.png"
    mine = user_file(target, b"\x89PNG\r\n\x1a\n my picture")
    drawn = []
    monkeypatch.setattr(maps, "figure", lambda cfg, path: drawn.append(path))
    assert maps.main([FAMILY, "--figure", str(target)]) == 2
    assert "--figure" in one_line(capsys.readouterr().err) and target.read_bytes() == mine and not drawn
    monkeypatch.undo()
    assert maps.main([FAMILY, "--figure", str(target), "--force"]) == 0
    assert rundir.project_wrote(target)  # the project's mark in the PNG's Software text: its own, replaced
    capsys.readouterr()


def test_report_out_and_figures_refuse_a_users_files_before_writing_any(tmp_path, capsys):
    fake_run(tmp_path / "runs" / "a")
    out = tmp_path / "report.md"
    mine = user_file(out, b"# my report\n")
    assert report.main([str(tmp_path / "runs"), "--out", str(out)]) == 2
    assert "--out" in one_line(capsys.readouterr().err) and out.read_bytes() == mine
    assert report.main([str(tmp_path / "runs"), "--out", str(out), "--force"]) == 0
    assert rundir.project_wrote(out)
    assert report.main([str(tmp_path / "runs"), "--out", str(out)]) == 0  # its own: replaced
    figures = tmp_path / "figures"
    figures.mkdir()
    picture = figures / "small_trajectories.png"
    own = user_file(picture, b"\x89PNG\r\n\x1a\n holiday")
    before = out.read_bytes()
    capsys.readouterr()
    assert report.main([str(tmp_path / "runs"), "--out", str(out), "--figures", str(figures)]) == 2
    err = one_line(capsys.readouterr().err)
    assert "--figures" in err and "small_trajectories.png" in err
    assert picture.read_bytes() == own and out.read_bytes() == before  # refused before anything was written
    assert report.main([str(tmp_path / "runs"), "--figures", str(figures), "--force"]) == 0
    assert rundir.project_wrote(picture)
    assert report.main([str(tmp_path / "runs"), "--figures", str(out)]) == 2  # a file is no folder
    assert "is a file" in one_line(capsys.readouterr().err)


def test_tune_refuses_a_users_folder_as_out(tmp_path, capsys):
    from uavbs_marl.cli import tune

    space = tmp_path / "space.toml"
    space.write_text("[dqn.lr_start]\nloguniform = [1e-4, 1e-3]\n")
    out = tmp_path / "mine"
    out.mkdir()
    (out / "best.toml").write_text("# my own best\n")
    args = ["--config", str(ROOT / "configs" / "paper_n1.toml"), "--space", str(space), "--out", str(out),
            "--fresh-seeds", "0"]
    assert tune.main(args) == 2
    err = one_line(capsys.readouterr().err)
    assert "--out" in err and "did not write" in err and (out / "best.toml").read_text() == "# my own best\n"


def test_sweep_refuses_a_users_folder_as_out(tmp_path, capsys):
    from helpers import tiny_config_dir

    from uavbs_marl.cli import sweep

    configs = tiny_config_dir(tmp_path / "configs")
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("my thesis\n")
    argv = ["--quick", "--configs", "tiny", "--learners", "tabular", "--config-dir", str(configs), "--out", str(out)]
    assert sweep.main(argv) == 2
    err = one_line(capsys.readouterr().err)
    assert "--out" in err and "did not write" in err and sorted(p.name for p in out.iterdir()) == ["thesis.tex"]
    (tmp_path / "empty").mkdir()
    assert sweep.is_sweep_folder(tmp_path / "new") and sweep.is_sweep_folder(tmp_path / "empty")
    fake_run(out / "a_run")  # a run directory of the project's: a sweep's folder
    assert sweep.is_sweep_folder(out)
