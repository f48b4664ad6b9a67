"""The README and the pages under docs/ as a new user reads them: every command they show runs (in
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
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
README = "\n".join(p.read_text() for p in PAGES)  # the README and the pages it links to, read as one


def readme_commands() -> list[str]:
    """Every command line in the README's ```bash blocks and in its `python -m ...` inline code."""
    cmds = []
    for block in re.findall(r"```bash\n(.*?)```", README, re.S):
        for line in block.splitlines():
            line = line.split("#", 1)[0].strip()
            if line:
                cmds.append(line)
    cmds += re.findall(r"`((?:python|make) [^`]+)`", README)
    return sorted(set(c.strip() for c in cmds))


# The quick form of each README command: the same program and options, with few episodes, into a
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
    "python -m benchmarks.run --only fleet": "python -m benchmarks.run --quick --only fleet --out-dir {tmp}/bench",
    "python -m uavbs_marl.evaluate RUN_DIR": "python -m uavbs_marl.evaluate {run} --episodes 100",
    "python -m uavbs_marl.evaluate runs/paper_n1_s0 --episodes 10000": "python -m uavbs_marl.evaluate {run} --episodes 100",
    **{c: "python -m uavbs_marl.train --config configs/paper_n2.toml --agent dqn --episodes 40 --out {tmp}/n2"
       for c in ("python -m uavbs_marl.train", "python -m uavbs_marl.train --config C")},
    "python -m uavbs_marl.plots RUN_DIR": "python -m uavbs_marl.plots {run}",
    "python -m uavbs_marl.sweep": "python -m uavbs_marl.sweep --quick --learners tabular --out {tmp}/sweep",
    "python -m uavbs_marl.sweep --workers 2": "python -m uavbs_marl.sweep --quick --learners tabular --out {tmp}/sweep",
    "python -m uavbs_marl.sweep --gap --configs clusters_n2 city30_n3":
        "python -m uavbs_marl.sweep --quick --gap --configs clusters_n2 --learners tabular --out {tmp}/sweep",
    # as logged in the README's sweep timing table
    "python -m uavbs_marl.sweep --gap --configs clusters_n2 city30_n3 --workers 2":
        "python -m uavbs_marl.sweep --quick --gap --configs clusters_n2 --learners tabular --out {tmp}/sweep",
    "python -m uavbs_marl.sweep --gap --configs city30_n3 clusters_n2 --workers 2":
        "python -m uavbs_marl.sweep --quick --gap --configs clusters_n2 --learners tabular --out {tmp}/sweep",
    "python -m uavbs_marl.sweep --goal --workers 2": "python -m uavbs_marl.sweep --quick --goal --learners tabular --out {tmp}/goal",
    # as logged in docs/sweep.md's PPO goal timing table (the longest configs first)
    "python -m uavbs_marl.sweep --goal --learners mappo --workers 2 --configs fleet_n8 fleet_n4 city30_n3 street_n2 "
    "paper_n3 clusters_n2 paper_n2 paper_n2_shared clusters_n2_shared --out runs/goal_ppo":
        "python -m uavbs_marl.sweep --quick --goal --learners mappo --episodes 256 --out {tmp}/goal_ppo",
    "python -m uavbs_marl.sweep --goal --learners ippo --workers 1 ...":  # docs/sweep.md's short form
        "python -m uavbs_marl.sweep --quick --goal --learners ippo --episodes 256 --out {tmp}/goal_ppo",
    # results/: the archive of a sweep (after the sweep, before the report), and the report on it
    **{c: "python -m uavbs_marl.archive {tmp}/goal_ppo {tmp}/results/goal_ppo" for c in (
        "python -m uavbs_marl.archive runs/X results/X", "python -m uavbs_marl.archive runs/goal_ppo results/goal_ppo",
        "python -m uavbs_marl.archive runs/ecosystem results/ecosystem",
        "python -m uavbs_marl.archive SRC DEST")},
    **{c: "python -m uavbs_marl.report {tmp}/results/goal_ppo" for c in (
        "python -m uavbs_marl.report DEST", "python -m uavbs_marl.report DIR")},
    "python -m uavbs_marl.report results/fleet_n4_ppo_settings": "python -m uavbs_marl.report results/fleet_n4_ppo_settings",
    "python -m uavbs_marl.report results/goal_mappo_fast": "python -m uavbs_marl.report results/goal_mappo_fast",
    "python -m uavbs_marl.report results/goal_ppo": "python -m uavbs_marl.report results/goal_ppo",
    **{f"python -m uavbs_marl.report results/{d}": f"python -m uavbs_marl.report results/{d}"
       for d in ("mappo_separate_networks", "mappo_hidden128", "mappo_separate_goal", "goal_ippo_fast",
                 "mappo_difference")},
    "python -m uavbs_marl.sweep --goal --learners mappo --workers 2 --configs fleet_n8 fleet_n4 city30_n3 street_n2 "
    "paper_n3 clusters_n2 paper_n2 paper_n2_shared clusters_n2_shared --out runs/goal_mappo_fast2":
        "python -m uavbs_marl.sweep --quick --goal --learners mappo --episodes 256 --out {tmp}/goal_ppo",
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
    # the table's goal study at 3.2 million episodes (its run of 2026-12-24 with the faster world step, the archive's):
    # as logged, the README's short form, and the tables (the six learners' goal table, the models table and the
    # table's three budgets, from the archives: they rewrite the pages)
    "python -m uavbs_marl.sweep --goal --learners tabular --workers 2 --configs fleet_n8 fleet_n4 city30_n3 street_n2 "
    "clusters_n2_shared clusters_n2 paper_n3 paper_n2_shared paper_n2 --out runs/goal_tabular_fast":
        "python -m uavbs_marl.sweep --quick --goal --learners tabular --out {tmp}/goal",
    "python -m uavbs_marl.sweep --goal --learners tabular --workers 2 --configs ... --out runs/goal_tabular_fast":
        "python -m uavbs_marl.sweep --quick --goal --learners tabular --out {tmp}/goal",
    "python -m uavbs_marl.docs --goal results/goal results/goal_tabular_3200k results/goal_mappo results/goal_ippo results/goal_ippo_n8": None,
    "python -m uavbs_marl.docs --models results/goal results/goal_tabular_3200k results/goal_mappo results/goal_ippo results/goal_ippo_n8": None,
    "python -m uavbs_marl.docs --budgets results/goal_tabular_800k results/goal_tabular results/goal_tabular_3200k": None,
    # the four older learners' goal study of 2026-12-23, as logged in docs/sweep.md
    **{f"python -m uavbs_marl.sweep --goal --learners tabular dqn vdn qmix --workers {w} --configs paper_n2 paper_n3 "
       "clusters_n2 paper_n2_shared clusters_n2_shared street_n2 city30_n3 fleet_n4 fleet_n8 --out runs/goal":
       "python -m uavbs_marl.sweep --quick --goal --learners tabular --out {tmp}/goal" for w in (1, 2)},
    "python -m uavbs_marl.docs --goal DEST": None,  # rewrites the pages: checked by --check
    "python -m uavbs_marl.docs --goal-ppo results/goal_mappo results/goal_ippo results/goal_ippo_n8": None,
    "python -m uavbs_marl.report runs/sweep": "python -m uavbs_marl.report {tmp}/sweep",
    "python -m uavbs_marl.report runs/goal": "python -m uavbs_marl.report {tmp}/goal",
    # Ray: tests/test_ray*.py run each of these (the --quick sweep on Ray, a cluster by --address, the search)
    "python -m uavbs_marl.sweep --backend ray": None,
    "python -m uavbs_marl.sweep --backend ray [--address HOST:PORT]": None,
    "python -m uavbs_marl.sweep --quick --backend ray": None,
    "python -m uavbs_marl.sweep --backend ray --address HEAD_IP:6379": None,
    "python -m uavbs_marl.tune": None,
    "python -m uavbs_marl.tune --config configs/city30_n1.toml --agent dqn --space configs/spaces/dqn.toml "
    "--samples 20 --seeds 3": None,
    # the study's commands, as study.json records them (tests/test_ray_tune.py runs the search and its check)
    **{f"python -m uavbs_marl.tune --config configs/{c}.toml --agent dqn --space configs/spaces/dqn.toml --samples 20 "
       f"--seeds 3 --episodes 13500 --workers 2 --out runs/tune/{c} --fresh-episodes 13500 27000": None
       for c in ("city30_n1", "city30_n3")},
    "python -m uavbs_marl.docs --tune runs/tune/city30_n1 runs/tune/city30_n3": None,  # checked by --check
    # docs/cluster.md's measurement of the backends: the same plan on each (the Ray one: tests/test_ray_faults.py, on
    # a cluster)
    "python -m uavbs_marl.sweep --configs paper_n2 --no-paper30 --seeds 1 --workers 2 --out runs/backends/local":
        "python -m uavbs_marl.sweep --quick --learners tabular --out {tmp}/sweep",
    "python -m uavbs_marl.sweep --configs paper_n2 --no-paper30 --seeds 1 --workers 2 --out runs/backends/ray --backend ray": None,
    "python -m uavbs_marl.docs --scale runs/backends/local runs/backends/ray --costs runs/backends/local "
    "runs/tune/city30_n1/fresh runs/goal": None,  # checked by --check
    # BenchMARL's venv only: tests/test_benchmarl.py runs the task's command (quick) and the study's machinery
    "make setup-benchmarl": None,
    "python -m uavbs_marl.integrations.benchmarl --algorithm mappo --config configs/clusters_n2.toml": None,
    "python -m uavbs_marl.integrations.benchmarl study --out runs/ecosystem --workers 2": None,
    "python -m uavbs_marl.docs --ecosystem results/ecosystem": None,  # rewrites docs/interop.md
    "python -m uavbs_marl.report results/ecosystem": "python -m uavbs_marl.report results/ecosystem",  # its archive
    "python -m uavbs_marl.report": "python -m uavbs_marl.report {tmp}/sweep",
    "python -m uavbs_marl.report runs/ecosystem": "python -m uavbs_marl.report {tmp}/sweep",  # the same program
    "python -m uavbs_marl.docs": "python -m uavbs_marl.docs --check",
    "python -m uavbs_marl.docs --sweep runs/sweep": None,
    "python -m uavbs_marl.sweep --goal --configs paper_n2_shared clusters_n2_shared street_n2 --out runs/models":
        "python -m uavbs_marl.sweep --quick --goal --configs paper_n2_shared --learners tabular --out {tmp}/models",
    "python -m uavbs_marl.docs --bench benchmarks/results.json": None,
    "python configs/generate.py": "python configs/generate.py --check",
    "python -m benchmarks.bench_experts": "python -m benchmarks.bench_experts --quick --out {tmp}/experts.json",
    "python -m uavbs_marl.reference CONFIG": "python -m uavbs_marl.reference configs/paper_n3.toml --json",
    "python -m uavbs_marl.reference CONFIG [--n-uavs N] [--association A] [--json]":
        "python -m uavbs_marl.reference configs/paper_n1.toml --n-uavs 3 --association all --json",
    "python -m uavbs_marl.docs --references": None,  # rewrites the README (a minute of solvers): its table is tested
    "python -m benchmarks.bench_reference": "python -m benchmarks.bench_reference --quick --out {tmp}/reference.json",
    "python -m uavbs_marl.docs --bench-reference benchmarks/results_reference.json": None,
    "python -m benchmarks.interference": "python -m benchmarks.interference --quick",
    "python -m benchmarks.los": "python -m benchmarks.los",
    "python -m uavbs_marl.train --config configs/family_uniform_n1.toml":
        "python -m uavbs_marl.train --config configs/family_uniform_n1.toml --train-maps 8 --episodes 256 --out {tmp}/family",
    "python -m uavbs_marl.generalise RUN_DIR": "python -m uavbs_marl.generalise {tmp}/family --maps 3",
    "python -m uavbs_marl.docs --generalisation results/generalise*": None,  # rewrites the README: checked by --check
    "python -m uavbs_marl.docs --generalisation DIR": None,
    # the shipped DAgger policy of the uniform family, flown on the paper's map
    "python -m uavbs_marl.generalise POLICY --on MAP.toml [MAP2.toml ...]":
        "python -m uavbs_marl.generalise results/dagger_family_uniform_n1/dagger_family_uniform_n1_s0 "
        "--on configs/paper_n1.toml --figure {tmp}/flown.png",
    "python -m uavbs_marl.maps CONFIG --figure PNG":
        "python -m uavbs_marl.maps configs/family_city_n2.toml --figure {tmp}/maps.png",
    "python -m uavbs_marl.maps CONFIG --baseline":
        "python -m uavbs_marl.maps configs/family_uniform_n1.toml --baseline --maps 5",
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


@pytest.mark.parametrize("name", ["reproduction", "references", "reference-speed", "goal-headline", "ecosystem", "models", "multi-uav", "goal", "goal-budgets", "goal-ppo", "benchmarks",
                                  "tune", "tune-detail", "scale", "config-reference", "cli-reference"])
def test_readme_has_generated_section(name):
    from uavbs_marl.docs import PAGES as SECTION_PAGES

    text = SECTION_PAGES[name].read_text()
    assert f"<!-- generated:{name} -->" in text and f"<!-- /generated:{name} -->" in text


def test_the_readme_links_every_page_and_stays_short():
    readme = (ROOT / "README.md").read_text()
    for page in PAGES[1:]:
        assert f"(docs/{page.name})" in readme, page.name
    assert len(readme.splitlines()) < 300


def test_every_relative_link_of_the_readme_and_docs_names_a_file_that_exists():
    """Links and images relative to the page they are on (docs/benchmarks.md once showed docs/docs/scaling.png)."""
    import re

    broken = []
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]:
        for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text()):
            path = target.split("#")[0]
            if path and "://" not in path and not path.startswith("mailto:") \
                    and not (page.parent / path).exists():
                broken.append(f"{page.relative_to(ROOT)}: {target}")
    assert not broken, broken


def test_the_readme_reads_in_the_order_a_newcomer_reads():
    """What the project is, the two commands, the environment in ten lines of code, the headline results,
    then links: the first code to paste comes before the results, and few words come before the first page."""
    readme = (ROOT / "README.md").read_text()
    order = [readme.index(h) for h in ("## Two commands", "```python", "## Results", "<!-- generated:references -->",
                                       "<!-- generated:goal-headline -->")]
    assert order == sorted(order)
    code = readme[readme.index("```python") + 9:readme.index("```", readme.index("```python") + 9)]
    assert len(code.strip().splitlines()) <= 10
    assert len(readme[:readme.index("](docs/")].split()) <= 1200
