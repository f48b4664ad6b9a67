"""The README and the pages under docs/ as a new user reads them: the README is a product page in a fixed
order and of a bounded length, the reference pages say what is (no dates), every command the pages show runs (in
quick mode), and the sections generated from the code are current."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numba
import pytest
from helpers import scaled

import uavbs_marl  # noqa: F401  (its import sets numba's cache folder)

ROOT = Path(__file__).parent.parent
README_PATH = ROOT / "README.md"
REFERENCE_PAGES = sorted((ROOT / "docs").glob("*.md"))  # what is and how to run it: no dates
STUDY_PAGES = sorted((ROOT / "docs" / "studies").glob("*.md"))  # one page per study: its dates and machines
PAGES = [README_PATH, *REFERENCE_PAGES, *STUDY_PAGES]
CHANGELOG = ROOT / "CHANGELOG.md"

# A generated section: <!-- generated:NAME --> ... <!-- /generated:NAME -->, written by python -m uavbs_marl.docs.
GENERATED = re.compile(r"<!-- generated:([\w-]+) -->.*?<!-- /generated:\1 -->", re.S)
# A date as the pages used to write them (2026-12-24, 2026-12-24 13:08), or a month's name with a year.
DATE = re.compile(r"\b(?:19|20)\d\d-[01]\d-[0-3]\d\b|\b(?:January|February|March|April|May|June|July|August|"
                  r"September|October|November|December) (?:\d{1,2}, )?(?:19|20)\d\d\b")
# The README's sections, in the order a newcomer reads them (issue 41): what it is and the map, the two
# commands, the environment, the paper reproduced, the yardstick, the goal table, one policy for many maps, the
# index of docs/, the dependencies.
README_SECTIONS = ["## Two commands", "## The environment in ten lines", "## The paper, reproduced",
                   "## The yardstick", "## The goal table", "## One policy for many maps", "## Documentation",
                   "## Dependencies"]
README_MAX_WORDS = 1500
MAX_LINE = 120
# The columns of a generated table that may hold a date: where and when its figures were measured.
PROVENANCE_COLUMNS = {"when", "date", "measured", "machine", "provenance", "made"}


def hand_written(text: str) -> str:
    """A page less its generated sections (their markers kept, so what surrounds them stays apart)."""
    return GENERATED.sub(lambda m: f"<!-- generated:{m.group(1)} -->\n<!-- /generated:{m.group(1)} -->", text)


def readme_words(text: str) -> int:
    """Words as a reader counts them: whitespace-separated tokens with a letter or digit (a table's pipes and
    rules are not words)."""
    return sum(1 for token in text.split() if re.search(r"[A-Za-z0-9]", token))


def readme_commands() -> list[str]:
    """Every command line the pages show by hand, in ```bash blocks and as `python -m ...` or `make ...` inline
    code. A generated section's commands are a record of what made its table (a sweep's log), not instructions:
    `python -m uavbs_marl.docs --check` keeps those current."""
    text = "\n".join(hand_written(p.read_text()) for p in PAGES)
    cmds = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        for line in block.splitlines():
            line = line.split("#", 1)[0].strip()
            if line:
                cmds.append(line)
    cmds += re.findall(r"`((?:python|make) [^`]+)`", text)
    return sorted(set(c.strip() for c in cmds))


# The quick form of each command the pages show: the same program and options, with few episodes, into a
# temporary folder. {tmp} is the test's folder, {run} a paper run made by the first command.
QUICK = {
    "make run": "python -m uavbs_marl.train --n-uavs 1 --episodes 200 --out {run}",
    # the same program as make run: one run serves both (train --force is tests/test_train_cli.py's)
    "python -m uavbs_marl.train --n-uavs 1": "python -m uavbs_marl.train --n-uavs 1 --episodes 200 --out {run}",
    "make test": None,  # this is the command running now
    "make test-fast": None,  # the same suite less the tests marked slow
    "make bench": "python -m benchmarks.run --quick --only env tabular --out-dir {tmp}/bench",
    "python -m benchmarks.run": "python -m benchmarks.run --quick --only env tabular --out-dir {tmp}/bench",
    "python -m benchmarks.run [--quick]": "python -m benchmarks.run --quick --only env tabular --out-dir {tmp}/bench",
    "python -m benchmarks.run --quick": "python -m benchmarks.run --quick --only env tabular --out-dir {tmp}/bench",
    "python -m benchmarks.run --only fleet": "python -m benchmarks.run --quick --only fleet --out-dir {tmp}/bench",
    "python -m uavbs_marl.evaluate RUN_DIR": "python -m uavbs_marl.evaluate {run} --episodes 100",
    **{c: "python -m uavbs_marl.train --config configs/paper_n2.toml --agent dqn --episodes 40 --out {tmp}/n2"
       for c in ("python -m uavbs_marl.train", "python -m uavbs_marl.train --config C")},
    "python -m uavbs_marl.plots RUN_DIR": "python -m uavbs_marl.plots {run}",
    "python -m uavbs_marl.sweep": "python -m uavbs_marl.sweep --quick --learners tabular --out {tmp}/sweep",
    "python -m uavbs_marl.sweep --workers 2": "python -m uavbs_marl.sweep --quick --learners tabular --out {tmp}/sweep",
    "python -m uavbs_marl.sweep --gap --configs clusters_n2 city30_n3":
        "python -m uavbs_marl.sweep --quick --gap --configs clusters_n2 --learners tabular --out {tmp}/sweep",
    "python -m uavbs_marl.sweep --goal --workers 2": "python -m uavbs_marl.sweep --quick --goal --learners tabular --out {tmp}/goal",
    "python -m uavbs_marl.sweep --goal --learners ippo --workers 1 ...":  # docs/sweep.md's short form
        "python -m uavbs_marl.sweep --quick --goal --learners ippo --episodes 256 --out {tmp}/goal_ppo",
    # results/: the archive of a sweep (after the sweep, before the report), and the report on it
    **{c: "python -m uavbs_marl.archive {tmp}/goal_ppo {tmp}/results/goal_ppo" for c in (
        "python -m uavbs_marl.archive runs/X results/X", "python -m uavbs_marl.archive SRC DEST")},
    **{c: "python -m uavbs_marl.report {tmp}/results/goal_ppo" for c in (
        "python -m uavbs_marl.report DEST", "python -m uavbs_marl.report DIR")},
    "python -m uavbs_marl.sweep --goal --learners ippo --workers 2 --configs fleet_n8 city30_n3 --out runs/goal_ippo_fast":
        "python -m uavbs_marl.sweep --quick --goal --learners ippo --episodes 256 --out {tmp}/goal_ppo",
    # IPPO's study of 2026-12-24 with MAPPO's fleet_n8 again (results/goal_ippo), and its fleet_n8 again, as logged
    "python -m uavbs_marl.sweep --goal --learners ippo --workers 2 --configs fleet_n8 --out runs/goal_ippo_n8":
        "python -m uavbs_marl.sweep --quick --goal --learners ippo --episodes 256 --out {tmp}/goal_ppo",
    "python -m uavbs_marl.sweep --goal --learners ippo mappo --workers 2 --configs fleet_n8 --out runs/goal_ppo_fast3":
        "python -m uavbs_marl.sweep --quick --goal --learners ippo --episodes 256 --out {tmp}/goal_ppo",
    "python -m uavbs_marl.sweep --goal --learners ippo --workers 2 --configs city30_n3 fleet_n4 street_n2 paper_n3 "
    "clusters_n2 paper_n2 paper_n2_shared clusters_n2_shared --out runs/goal_ppo_fast3":
        "python -m uavbs_marl.sweep --quick --goal --learners ippo --episodes 256 --out {tmp}/goal_ppo",
    "python -m uavbs_marl.sweep --goal --learners mappo --workers 2 --configs ... --out runs/goal_mappo_sep":
        "python -m uavbs_marl.sweep --quick --goal --learners mappo --episodes 256 --out {tmp}/goal_ppo",
    # Ray: tests/test_ray*.py run each of these (the --quick sweep on Ray, a cluster by --address, the search)
    "python -m uavbs_marl.sweep --backend ray": None,
    "python -m uavbs_marl.sweep --quick --backend ray": None,
    "python -m uavbs_marl.sweep --backend ray --address HEAD_IP:6379": None,
    "python -m uavbs_marl.tune": None,
    "python -m uavbs_marl.tune --config configs/city30_n1.toml --agent dqn --space configs/spaces/dqn.toml "
    "--samples 20 --seeds 3": None,
    "python -m uavbs_marl.docs --scale runs/backends/local runs/backends/ray --costs runs/backends/local "
    "runs/tune/city30_n1/fresh runs/goal": None,  # checked by --check
    # BenchMARL's venv only: tests/test_benchmarl.py runs the task's command (quick) and the study's machinery
    "make setup-benchmarl": None,
    "python -m uavbs_marl.integrations.benchmarl --algorithm mappo --config configs/clusters_n2.toml": None,
    "python -m uavbs_marl.integrations.benchmarl study --out runs/ecosystem --workers 2": None,
    "python -m uavbs_marl.report": "python -m uavbs_marl.report {tmp}/sweep",
    "python -m uavbs_marl.report runs/ecosystem": "python -m uavbs_marl.report {tmp}/sweep",  # the same program
    "python -m uavbs_marl.docs": None,  # test_generated_sections_are_current runs it (--check), in this process
    "python -m uavbs_marl.docs --bench benchmarks/results.json": None,
    "python configs/generate.py": "python configs/generate.py --check",
    "python -m benchmarks.bench_experts": "python -m benchmarks.bench_experts --quick --out {tmp}/experts.json",
    "python -m uavbs_marl.reference CONFIG": "python -m uavbs_marl.reference configs/paper_n3.toml --json",
    "python -m uavbs_marl.reference CONFIG [--n-uavs N] [--association A] [--json]":
        "python -m uavbs_marl.reference configs/paper_n1.toml --n-uavs 3 --association all --json",
    "python -m uavbs_marl.docs --references": None,  # rewrites docs/references.md (a minute of solvers)
    "python -m benchmarks.bench_reference": "python -m benchmarks.bench_reference --quick --out {tmp}/reference.json",
    "python -m uavbs_marl.docs --bench-reference benchmarks/results_reference.json": None,
    "python -m benchmarks.bench_cache_check":
        "python -m benchmarks.bench_cache_check --quick --repeats 1 --out {tmp}/cache_check.json",
    "python -m benchmarks.interference": "python -m benchmarks.interference --quick",
    "python -m benchmarks.los": "python -m benchmarks.los",
    "python -m benchmarks.al_hourani": "python -m benchmarks.al_hourani --maps 1",
    "python -m benchmarks.energy": "python -m benchmarks.energy",
    "python -m uavbs_marl.train --config configs/family_uniform_n1.toml":
        "python -m uavbs_marl.train --config configs/family_uniform_n1.toml --train-maps 8 --episodes 256 --out {tmp}/family",
    "python -m uavbs_marl.generalise RUN_DIR": "python -m uavbs_marl.generalise {tmp}/family --maps 3",
    "python -m uavbs_marl.docs --generalisation DIR": None,
    # the shipped DAgger policy of the uniform family, flown on the paper's map
    "python -m uavbs_marl.generalise POLICY --on MAP.toml [MAP2.toml ...]":
        "python -m uavbs_marl.generalise results/dagger_family_uniform_n1/dagger_family_uniform_n1_s0 "
        "--on configs/paper_n1.toml --figure {tmp}/flown.png",
    # the same flight, as docs/studies/dagger.md shows it (one run of the quick form serves all three)
    "python -m uavbs_marl.generalise RUN_DIR --on configs/paper_n1.toml":
        "python -m uavbs_marl.generalise results/dagger_family_uniform_n1/dagger_family_uniform_n1_s0 "
        "--on configs/paper_n1.toml --figure {tmp}/flown.png",
    "python -m uavbs_marl.generalise results/dagger_family_uniform_n1/dagger_family_uniform_n1_s0 --on\nconfigs/paper_n1.toml":
        "python -m uavbs_marl.generalise results/dagger_family_uniform_n1/dagger_family_uniform_n1_s0 "
        "--on configs/paper_n1.toml --figure {tmp}/flown.png",
    # the DAgger study's runs (minutes each): tests/test_imitation.py and tests/test_warm_start.py train the same
    # learners small; the benchmark measures speed, which the suite does not
    "python -m benchmarks.bench_dagger": None,
    "python -m uavbs_marl.train --config configs/imitation/family_uniform_n1_dagger.toml --agent dagger": None,
    "python -m uavbs_marl.train --config configs/imitation/family_uniform_n1_dagger_regret.toml\n--agent dagger --seed S":
        None,
    "python -m uavbs_marl.train --config configs/imitation/family_uniform_n1_ippo_warm.toml\n--agent ippo": None,
    "python -m uavbs_marl.train --config configs/paper_n2.toml --agent dagger --seed S": None,
    "python -m uavbs_marl.train --config C --agent dagger --seed 0": None,
    # DAgger's goal study (docs/studies/dagger.md) and its archive with the checkpoints
    # (not run here: the goal sweep's quick form runs in tests/test_sweep.py's end-to-end test, dagger trains in
    # tests/test_imitation.py and archive with checkpoints in tests/test_generalise_on.py; 25 s of the suite's CPU)
    "python -m uavbs_marl.sweep --goal --learners dagger --workers 2 --configs ... --out runs/goal_dagger": None,
    "python -m uavbs_marl.archive runs/goal_dagger results/goal_dagger --checkpoints": None,
    "python -m uavbs_marl.train --config configs/family_spread_n1.toml\n--agent dagger --seed S": None,
    "python -m uavbs_marl.maps configs/family_spread_n1.toml --baseline":
        "python -m uavbs_marl.maps configs/family_spread_n1.toml --baseline --maps 3",
    "python -m uavbs_marl.maps CONFIG --figure PNG":
        "python -m uavbs_marl.maps configs/family_city_n2.toml --figure {tmp}/maps.png",
    "python -m uavbs_marl.maps CONFIG --baseline":
        "python -m uavbs_marl.maps configs/family_uniform_n1.toml --baseline --maps 5",
    # docs/datasets.md: the dataset command and each shipped dataset's, on 3 episodes
    **{c: "python -m uavbs_marl.dataset configs/paper_n2.toml --policy optimal --episodes 3 --reference-episodes 3 "
          "--out {tmp}/dataset"
       for c in ("python -m uavbs_marl.dataset", "python -m uavbs_marl.dataset CONFIG --policy optimal|circle|random|RUN_DIR --episodes N --out DIR",
                 *(f"python -m uavbs_marl.dataset configs/{name}.toml --policy {policy} --episodes {n} --out data/{name}_{policy}"
                   for name, policy, n in (("paper_n1", "optimal", 1000), ("paper_n1", "random", 1000),
                                           ("paper_n2", "optimal", 1000), ("family_uniform_n1", "optimal", 1000),
                                           ("family_city_n2", "optimal", 200))))},
    # a run of one map, trained by the first command (the paper's map: the uniform family's size, N and T)
    "python -m uavbs_marl.maps CONFIG --score RUN_DIR":
        "python -m uavbs_marl.maps configs/family_uniform_n1.toml --score {run} --maps 3",
}


def test_every_readme_command_has_a_quick_form():
    missing = [c for c in readme_commands() if c not in QUICK]
    assert not missing, f"README commands without a quick form in tests/test_readme.py: {missing}"


def test_every_quick_form_is_of_a_command_the_pages_show():
    """A command the pages no longer show takes its quick form with it (a dead one costs the suite its run)."""
    shown = set(readme_commands())
    dead = [c for c in QUICK if c not in shown]
    assert not dead, f"quick forms in tests/test_readme.py of commands no page shows: {dead}"


@pytest.mark.slow(seconds=170)
def test_readme_commands_run_in_quick_mode(tmp_path):
    run = tmp_path / "paper"
    def stage(q):  # producers before consumers: train, then sweep, then the rest, report last
        return 0 if ".train" in q else 1 if ".sweep" in q else 3 if ".report" in q else 2

    # each distinct quick command once: several README commands share one (make bench, benchmarks.run)
    order = sorted(dict.fromkeys(QUICK[c] for c in readme_commands() if QUICK.get(c)), key=stage)
    # a new user's shell: a home of its own (no caches, no settings), but numba's compiled code where this
    # session's is (machine code, not the user's state: a home of its own compiled it again in every command),
    # and the package where this session finds it
    env = {"MPLBACKEND": "Agg", "PATH": "/usr/bin:/bin", "HOME": str(tmp_path),
           "NUMBA_CACHE_DIR": str(Path(numba.config.CACHE_DIR).parent)}
    env.update({k: os.environ[k] for k in ("PYTHONPATH", "PYTHONPYCACHEPREFIX", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
                if k in os.environ})  # (and the suite's one thread per torch: conftest.py)
    # one shell (tests/readme_shell.py) forks a process per command, each from the same pre-imported state
    lines = [quick.format(tmp=tmp_path, run=run) for quick in order]
    proc = subprocess.run([sys.executable, str(ROOT / "tests" / "readme_shell.py"), str(tmp_path / "_logs"),
                           *map(json.dumps, lines)], cwd=ROOT, capture_output=True, text=True, env=env,
                          timeout=scaled(3600))  # a hang's limit, not a speed test: the commands take 1 to 2 min
    assert proc.returncode == 0, proc.stderr[-3000:]
    done = [json.loads(r) for r in proc.stdout.splitlines() if r.startswith("{")]
    assert [d["cmd"] for d in done] == lines, proc.stdout[-2000:] + proc.stderr[-2000:]
    for d in done:
        assert d["rc"] == 0, f"{d['cmd']}\n{Path(d['log']).read_text()[-3000:]}"


def test_generated_sections_are_current():
    from uavbs_marl.docs import main

    assert main(["--check"]) == 0, "README.md is stale: run python -m uavbs_marl.docs"


def _section_names():
    from uavbs_marl.docs import PAGES as SECTION_PAGES

    return sorted(SECTION_PAGES)


@pytest.mark.parametrize("name", _section_names())
def test_every_generated_section_has_one_place(name):
    """Each section the docs program writes has its markers on exactly one page, the README or one under docs/
    (a section may move to another page, never be lost or written twice)."""
    pages = [p for p in [README_PATH, *sorted((ROOT / "docs").rglob("*.md"))]
             if f"<!-- generated:{name} -->" in p.read_text() and f"<!-- /generated:{name} -->" in p.read_text()]
    assert len(pages) == 1, f"generated:{name} is on {[str(p.relative_to(ROOT)) for p in pages]}"


def test_the_readme_is_in_the_order_a_newcomer_reads():
    """Its sections are exactly the issue's, in its order; the map comes before the commands, the environment's
    code is at most ten lines, and each result sits in its own section."""
    readme = README_PATH.read_text()
    assert readme.startswith("# "), "the README opens with the project's name"
    assert re.findall(r"^## .*$", readme, re.M) == README_SECTIONS
    assert "## " not in readme.split("\n", 1)[1].split("![", 1)[0], "the map is the first thing after the intro"

    def section(heading):
        start = readme.index(heading)
        nxt = readme.find("\n## ", start + 1)
        return readme[start:nxt if nxt > 0 else None]

    code = re.findall(r"```python\n(.*?)```", section("## The environment in ten lines"), re.S)
    assert len(code) == 1 and len(code[0].strip().splitlines()) <= 10
    paper = section("## The paper, reproduced")
    assert "<!-- generated:reproduction -->" in paper and "fig3_learning_curves.png" in paper
    assert "<!-- generated:goal-headline -->" in section("## The goal table")
    assert "<!-- generated:generalisation-headline -->" in section("## One policy for many maps")
    yardstick = section("## The yardstick").split("\n", 1)[1].strip()
    assert "\n\n" not in yardstick, "the yardstick is one paragraph"


def test_the_readme_is_short():
    readme = README_PATH.read_text()
    words = readme_words(readme)
    assert words <= README_MAX_WORDS, f"README.md has {words} words (at most {README_MAX_WORDS})"
    long = [f"{len(line)} chars: {line[:60]}" for line in hand_written(readme).splitlines()
            if len(line) > MAX_LINE]
    assert not long, f"README.md lines over {MAX_LINE} characters: {long}"


def test_the_readme_names_no_date_no_run_folder_and_no_archive():
    """What a figure is and how to make it stays; when, on what machine and in which folder it was made is the
    study page's. Inside a generated section a date may stand only in a provenance column of a table."""
    readme = README_PATH.read_text()
    own = hand_written(readme)
    assert not DATE.findall(own), DATE.findall(own)
    assert not re.findall(r"\bresults/\w+", own), re.findall(r"\bresults/\w+", own)
    assert not re.findall(r"\bruns/\w+/", own), "run folders belong to the study pages"
    for m in GENERATED.finditer(readme):
        header = None
        for line in m.group(0).splitlines():
            cells = [c.strip().lower() for c in line.strip().strip("|").split("|")] if line.startswith("|") else None
            if cells and header is None:
                header = cells
            elif not cells:
                header = None
            if not DATE.search(line):
                continue
            assert cells and header, f"generated:{m.group(1)}: a date outside a table: {line[:120]}"
            bad = [header[i] for i, c in enumerate(cells) if DATE.search(c) and i < len(header)
                   and header[i] not in PROVENANCE_COLUMNS]
            assert not bad, f"generated:{m.group(1)}: a date in the column(s) {bad}"


@pytest.mark.parametrize("page", REFERENCE_PAGES, ids=lambda p: p.name)
def test_a_reference_page_has_no_date(page):
    """The reference pages say what is, not when: dates live in docs/studies/*.md and CHANGELOG.md."""
    dates = DATE.findall(hand_written(page.read_text()))
    assert not dates, f"{page.name}: {dates}"


def test_the_readme_indexes_every_page_in_one_line_each():
    readme = README_PATH.read_text()
    index = readme[readme.index("## Documentation"):readme.index("## Dependencies")]
    for page in [*REFERENCE_PAGES, *STUDY_PAGES, CHANGELOG]:
        link = f"({page.relative_to(ROOT)})"
        lines = [line for line in index.splitlines() if link in line]
        assert len(lines) == 1 and lines[0].startswith("- "), f"{link}: one line of the index each"


def test_the_changelog_keeps_a_changelog():
    """Keep a Changelog's form: versions as second-level headings, newest first, what is new under
    [Unreleased], each version's changes grouped under its kinds."""
    text = CHANGELOG.read_text()
    versions = re.findall(r"^## \[([^\]]+)\]", text, re.M)
    assert versions[:2] == ["Unreleased", "0.1.0"], versions
    kinds = set(re.findall(r"^### (\w+)", text, re.M))
    assert kinds and kinds <= {"Added", "Changed", "Deprecated", "Removed", "Fixed", "Security"}, kinds
    import tomllib

    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert version in versions, f"pyproject's version {version} has no section"


def test_every_relative_link_of_the_readme_and_docs_names_a_file_that_exists():
    """Links and images relative to the page they are on (docs/benchmarks.md once showed docs/docs/scaling.png)."""
    broken = []
    for page in [README_PATH, CHANGELOG, *sorted((ROOT / "docs").rglob("*.md"))]:
        for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text()):
            path = target.split("#")[0]
            if path and "://" not in path and not path.startswith("mailto:") \
                    and not (page.parent / path).exists():
                broken.append(f"{page.relative_to(ROOT)}: {target}")
    assert not broken, broken
