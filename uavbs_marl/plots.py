"""The figures of a run, made from its run directory alone (config.toml, metrics.csv, summary.json).

    python -m uavbs_marl.plots RUN_DIR [RUN_DIR ...]

fig2_trajectory.png: each learner's greedy trajectory on the Fig. 2 map, the exact optimum's beside
it, and the table's four Q-values at the start cell, as in the paper's Fig. 2. With moving users,
their routes too, and the users' and UAVs' positions at a few marked steps.
fig3_learning_curves.png: the mean sum rate of each training episode, smoothed, on the paper's axes
(episodes 0 to 160,000, rate 0 to 2), the optimum as a line; a second panel shows the whole run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from .agents import registry
from .config import load_config
from .envs.render import default_marks, draw_map
from .envs.scenario import Scenario
from .references.bracket import closed
from .rundir import PNG_SOFTWARE, atomic_open

OPTIMUM_LABEL, OPTIMUM_COLOR = "exact optimum", "tab:green"


def label(kind: str) -> str:
    """A learner's name in figures and tables: its registry entry's label (the name itself if it is not
    registered in this process, e.g. a plugin's run read without the plugin)."""
    return registry.LEARNERS[kind].label if kind in registry.LEARNERS else kind


def color(kind: str) -> str | None:
    return registry.LEARNERS[kind].color if kind in registry.LEARNERS else None


FILE_BACKENDS = ("agg", "pdf", "svg", "cairo")


def pyplot():
    """matplotlib.pyplot, on a file backend (Agg unless MPLBACKEND names another file backend): imported when
    a figure is drawn, not when a module is."""
    if "matplotlib" not in sys.modules and os.environ.get("MPLBACKEND", "").strip().lower() not in FILE_BACKENDS:
        # figures are files: whatever MPLBACKEND names (a window, or nothing matplotlib knows, on which importing it
        # fails), they are drawn by Agg
        os.environ["MPLBACKEND"] = "Agg"
    import matplotlib  # imported when a figure is drawn, not by every module that imports this one

    backend = matplotlib.get_backend().lower()
    if backend not in FILE_BACKENDS:
        matplotlib.use("Agg")  # figures are files; never open a window from a training run
    import matplotlib.pyplot as plt

    return plt


def read_metrics(run_dir: Path, max_points: int | None = None) -> dict[str, dict[str, np.ndarray]]:
    """metrics.csv as {learner: {column: array}}, one value per episode.

    With `max_points`, each learner's episodes are averaged in consecutive blocks so that at most
    about 2 x max_points values remain ("episode" then holds each block's mean episode). The file is
    parsed in chunks by numpy, so a run of millions of episodes plots in seconds and little memory."""
    path = Path(run_dir) / "metrics.csv"
    full: dict[str, list[np.ndarray]] = {}
    bins: dict[str, _Bins] = {}
    with path.open() as fh:
        header = fh.readline().strip().split(",")
        while True:
            lines = fh.readlines(1 << 25)  # about 32 MB of text at a time
            if not lines:
                break
            kinds = np.array([ln[: ln.index(",")] for ln in lines])
            values = np.loadtxt(lines, delimiter=",", usecols=range(1, len(header)), ndmin=2)
            for kind in dict.fromkeys(kinds.tolist()):
                rows = values[kinds == kind]
                if max_points is None:
                    full.setdefault(kind, []).append(rows)
                else:
                    bins.setdefault(kind, _Bins(len(header) - 1, max_points)).add(rows)
    if max_points is None:
        return {k: dict(zip(header[1:], np.concatenate(v).T)) for k, v in full.items()}
    return {k: dict(zip(header[1:], b.means().T)) for k, b in bins.items()}


class _Bins:
    """Means of consecutive blocks of rows; the block doubles whenever the bins would pass 2 x limit."""

    def __init__(self, width: int, limit: int):
        self.cap, self.block = 2 * max(1, limit), 1
        self.sums = np.zeros((self.cap, width))
        self.counts = np.zeros(self.cap, dtype=np.int64)
        self.n = 0  # bins in use; all but the last hold exactly `block` rows

    def add(self, rows: np.ndarray) -> None:
        i = 0
        while i < len(rows):
            if self.n and self.counts[self.n - 1] < self.block:  # top up the last bin
                take = min(self.block - self.counts[self.n - 1], len(rows) - i)
                self.sums[self.n - 1] += rows[i:i + take].sum(axis=0)
                self.counts[self.n - 1] += take
                i += take
                continue
            if self.n == self.cap:
                self._halve()
                continue
            full = min((len(rows) - i) // self.block, self.cap - self.n)
            if full == 0:  # fewer rows left than a block: they open a new, partial bin
                self.n += 1
                continue
            blocks = rows[i:i + full * self.block].reshape(full, self.block, -1).sum(axis=1)
            self.sums[self.n:self.n + full] = blocks
            self.counts[self.n:self.n + full] = self.block
            self.n += full
            i += full * self.block

    def _halve(self) -> None:
        """Merge pairs of (full) bins: half as many bins of twice the block."""
        m = self.n // 2
        self.sums[:m] = self.sums[0:2 * m:2] + self.sums[1:2 * m:2]
        self.counts[:m] = self.counts[0:2 * m:2] + self.counts[1:2 * m:2]
        self.sums[m:] = 0
        self.counts[m:] = 0
        self.n = m
        self.block *= 2

    def means(self) -> np.ndarray:
        return self.sums[: self.n] / self.counts[: self.n, None]


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Moving average over `window` episodes (shorter at the start), the paper's curves being smoothed."""
    window = max(1, min(window, len(values)))
    c = np.cumsum(np.insert(values, 0, 0.0))
    out = np.empty(len(values))
    out[window - 1:] = (c[window:] - c[:-window]) / window
    head = np.arange(1, window)
    out[: window - 1] = c[1:window] / head
    return out


def fig2_trajectory(run_dir: Path, scenario: Scenario, summary: dict) -> Path:
    plt = pyplot()
    panels = [(k, s["trajectory"]) for k, s in summary["learners"].items()]
    ref = summary["reference"]
    if ref.get("trajectory"):
        panels.append(("optimum", ref["trajectory"]))
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 5.4), squeeze=False)
    for i, (ax, (kind, traj)) in enumerate(zip(axes[0], panels)):
        cells = np.stack([np.asarray(traj[f"uav_{n}"]) for n in range(scenario.n_uavs)], axis=1)  # [T+1, N, 2]
        draw_map(ax, scenario, trajectories=cells, legend=i == len(panels) - 1, marks=flight_marks(scenario))
        if kind == "optimum":
            title = f"{reference_label(ref)}: {ref['lower']:.3f} bit/s/Hz"
        else:
            s = summary["learners"][kind]
            title = f"{label(kind)}, {s['episodes']:,} episodes: {s['mean_sum_rate']:.3f}"
            if s.get("fraction_of_reference"):
                title += f" ({100 * s['fraction_of_reference']:.1f} %)"
            if "q_start" in s:
                _annotate_q(ax, scenario, s["q_start"])
        ax.set_title(title, fontsize=10)
    fig.suptitle(f"{scenario.name}: greedy trajectories (expected mean sum rate, bit/s/Hz)")
    fig.tight_layout()
    return save_figure(fig, Path(run_dir) / "fig2_trajectory.png")


def reference_label(ref: dict) -> str:
    """'exact optimum' where the bracket is closed, else the best flights found with the certified gap."""
    if closed(ref["lower"], ref["upper"]):
        return OPTIMUM_LABEL
    return f"best flights found (within {100 * ref['gap']:.2f} % of the optimum)"


def flight_marks(scenario: Scenario) -> tuple[int, ...]:
    """The steps a trajectory picture marks: a few spread over the flight when users move (who was near
    whom when), none when they stand (the trajectory says it all)."""
    return default_marks(scenario) if scenario.moving else ()


def _annotate_q(ax, scenario: Scenario, q) -> None:
    """The four Q-values at the start cell, placed beside it like the arrows of the paper's Fig. 2."""
    x, y = scenario.landing[0] + 0.5
    names = ("Q[0] up", "Q[1] right", "Q[2] down", "Q[3] left")
    best = int(np.argmax(q))
    text = "\n".join(("> " if i == best else "  ") + f"{n}: {v:.2f}" for i, (n, v) in enumerate(zip(names, q)))
    ax.annotate(text, xy=(x, y), xytext=(x + 2.0, y + 1.5), fontsize=7, family="monospace",
                bbox=dict(boxstyle="round", fc="white", alpha=0.85), arrowprops=dict(arrowstyle="->", lw=0.8))


def fig3_learning_curves(run_dir: Path, metrics: dict, summary: dict) -> Path:
    plt = pyplot()
    opt = summary["reference"].get("lower")
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.4))
    for ax, paper_axes in zip(axes, (True, False)):
        for kind, m in metrics.items():
            ep, rate = m["episode"], m["mean_sum_rate"]
            per_point = (ep[-1] - ep[0]) / max(len(ep) - 1, 1) if len(ep) > 1 else 1.0  # episodes a value stands for
            window = max(1, len(rate) // 200)
            ax.plot(ep, smooth(rate, window), color=color(kind), lw=1.2,
                    label=f"{label(kind)} (moving mean of {window * per_point:,.0f} episodes)")
        if opt is not None:
            ax.axhline(opt, color=OPTIMUM_COLOR, ls="--", lw=1, label=f"{reference_label(summary['reference'])} {opt:.3f}")
        rand = summary["reference"].get("random_mean_sum_rate")
        if rand is not None:
            ax.axhline(rand, color="gray", ls=":", lw=1, label=f"random moves {rand:.3f}")
        ax.set_xlabel("Episode")
        ax.set_ylabel("Expected Sum Rate [(bit/s)/Hz]")
        ax.set_ylim(0, 2)
        ax.grid(alpha=0.3)
        if paper_axes:
            ax.set_xlim(0, 160_000)
            ax.set_title("the paper's axes (Fig. 3)")
        else:
            ax.set_xlim(left=0)
            ax.set_title("whole run")
    axes[0].legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    return save_figure(fig, Path(run_dir) / "fig3_learning_curves.png")


def save_figure(fig, path: Path) -> Path:
    """Write the figure atomically (a reader never sees half a PNG) and close it."""
    try:
        with atomic_open(path, "wb") as fh:
            fig.savefig(fh, format="png", dpi=110, metadata={"Software": PNG_SOFTWARE})  # the project's mark
    finally:
        pyplot().close(fig)
    return path


def make_figures(run_dir: str | Path) -> list[Path]:
    run_dir = Path(run_dir)
    scenario = load_config(run_dir / "config.toml").scenario  # a family's run: the map its summary flew
    summary = json.loads((run_dir / "summary.json").read_text())
    metrics = read_metrics(run_dir, max_points=20_000)
    return [fig2_trajectory(run_dir, scenario, summary), fig3_learning_curves(run_dir, metrics, summary)]


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uavbs plots", description="Redraw a run's figures.")
    p.add_argument("run_dirs", nargs="+", type=Path)
    return p


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    failed = 0
    for d in args.run_dirs:  # a run directory that cannot be drawn is named, the others are drawn
        try:
            paths = make_figures(d)
        except (OSError, ValueError, KeyError, TypeError, IndexError, AttributeError) as err:
            print(f"error: {d}: cannot draw its figures ({_error_text(err)})", file=sys.stderr)
            failed += 1
            continue
        for path in paths:
            print(path)
    return 2 if failed else 0


def _error_text(err: BaseException) -> str:
    """One line of what is wrong: the file and the reason, for a torn, foreign or missing run file."""
    if isinstance(err, OSError):
        return f"{err.filename}: {err.strerror or err}" if err.filename else str(err.strerror or err)
    if isinstance(err, json.JSONDecodeError):
        return f"summary.json is not JSON ({err})"
    if isinstance(err, UnicodeDecodeError):
        return "a file is not text"
    if isinstance(err, KeyError):
        return f"summary.json has no {err}"
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0][:200] if text else ''}"


if __name__ == "__main__":
    sys.exit(main())
