"""The tooling that reads finished runs and writes this repository's pages: not needed to train or evaluate.

- `markdown`: the one table renderer every table of `report` and `docs` goes through, and the score cells;
- `archives`: what `results/` holds (the archive's marker, its files, the content digest of each run);
- `runs`: finished run directories read and checked (digest, damage, values outside the reference's bracket);
- `tables`: the tables of runs (goal, models, ecosystem, references, budgets, tune, ...), shared by both programs;
- `figures`: the pictures the pages show (flights, the generalisation curve, the worst maps);
- `sections`: the bodies of the pages' generated sections, each from its sources;
- `manifest`: `results/index.toml`, which archive is which study and feeds which section;
- `pages`: where a section's `<!-- generated:NAME -->` block is (README.md or docs/**/*.md) and its rewrite.

`uavbs_marl/cli/report.py` and `cli/docs.py` are the programs over it.
"""
