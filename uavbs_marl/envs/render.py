"""Drawing the scenario map (as in the paper's Fig. 2) and the UAVs' trajectories, with matplotlib.

`draw_map` draws onto any matplotlib Axes, so the environments' ``render()`` and the training
figures share one picture of the world. `FrameRenderer` is what the environments use: it keeps one
off-screen figure (or one window, in human mode) and redraws it per frame.

Coordinates are the scenario's: cell (i, j) is the square [i, i+1] x [j, j+1], x to the right and y
upwards, users and obstacles in grid units. A trajectory is a sequence of cells; it is drawn through
the cell centres.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np

# Gray of a cell shadowed for one user and for all users (1 = white); several users in between.
SHADOW_ONE = 0.84
SHADOW_ALL = 0.58
OBSTACLE_COLOR = "0.25"
USER_COLOR = "black"


def shadow_levels(scenario) -> np.ndarray:
    """int [width, height]: for how many users each cell is shadowed (0..K)."""
    return scenario.shadow_map().sum(axis=0)


def shadow_gray(count: np.ndarray, n_users: int) -> np.ndarray:
    """Gray values in [0, 1] for shadow counts: white unshadowed, SHADOW_ONE for one user, darker
    with each further user, SHADOW_ALL when shadowed for all of them."""
    count = np.asarray(count)
    if n_users <= 1:
        return np.where(count > 0, SHADOW_ONE, 1.0)
    frac = (count - 1) / (n_users - 1)
    return np.where(count > 0, SHADOW_ONE + (SHADOW_ALL - SHADOW_ONE) * frac, 1.0)


def _as_trajectories(trajectories) -> list[np.ndarray]:
    """Normalise the accepted trajectory forms to a list of int arrays [L_n, 2]."""
    if trajectories is None:
        return []
    if isinstance(trajectories, np.ndarray) or (
        isinstance(trajectories, Sequence) and len(trajectories) and np.ndim(trajectories[0]) == 1
    ):
        arr = np.asarray(trajectories)
        if arr.ndim == 2 and arr.shape[-1] == 2:  # [L, 2]: one UAV
            return [arr]
        if arr.ndim == 3 and arr.shape[-1] == 2:  # [L, N, 2]: as Rollout.cells[b]
            return [arr[:, n] for n in range(arr.shape[1])]
        raise ValueError(f"trajectories must have shape [L, 2] or [L, N, 2] (cells), got {arr.shape}")
    out = []
    for n, tr in enumerate(trajectories):
        arr = np.asarray(tr)
        if arr.ndim != 2 or arr.shape[-1] != 2:
            raise ValueError(f"trajectory {n} must have shape [L, 2] (cells), got {arr.shape}")
        out.append(arr)
    return out


def uav_colors(n: int) -> list:
    """The colour of each UAV (matplotlib's tab10 cycle, UAV n gets entry n mod 10)."""
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def draw_map(
    ax,
    scenario,
    trajectories=None,
    *,
    show_shadow: bool = True,
    show_grid: bool = True,
    show_landing: bool = True,
    label_users: bool = True,
    colors: Sequence | None = None,
    uav_labels: Sequence[str] | None = None,
    legend: bool = True,
    title: str | None = None,
    linewidth: float = 2.0,
):
    """Draw `scenario` on the matplotlib Axes `ax` in the manner of the paper's Fig. 2.

    Layers, bottom to top: shadowing (cells without line of sight to a user in light gray, darker
    the more users they are shadowed for; darkest for all users), the grid, obstacle footprints
    (dark and hatched where they block the UAV, i.e. at least as tall as the altitude; only hatched
    where they only shadow), users (black triangles, numbered from 1 as in the paper), landing
    cells (a square per UAV in its colour), and each UAV's trajectory through the cell centres:
    a line (its Line2D has gid "trajectory n"), an arrow on its last move and a dot at its
    current cell.

    Args:
        ax: the matplotlib Axes to draw on (it is not cleared first).
        scenario: the `uavbs_marl.Scenario`.
        trajectories: the visited cells, one of: None (the map alone); an int array [L, 2] (one
            UAV); an array [L, N, 2] (time-major, as `Rollout.cells[b]`); or a list of N arrays
            [L_n, 2]. Entry 0 is the start (the landing cell).
        show_shadow, show_grid, show_landing: draw those layers.
        label_users: write each user's number next to its marker.
        colors: one matplotlib colour per UAV (default: `uav_colors`).
        uav_labels: legend label per UAV (default "UAV 0", "UAV 1", ...).
        legend: add a legend (outside the map, to the right).
        title: axes title.
        linewidth: trajectory line width in points.

    Returns:
        `ax`, with equal aspect and limits [0, width] x [0, height].
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Rectangle

    W, H = scenario.width, scenario.height
    trajs = _as_trajectories(trajectories)
    n_lines = max(len(trajs), scenario.n_uavs if show_landing else 0)
    colors = list(colors) if colors is not None else uav_colors(n_lines)
    if len(colors) < n_lines:
        raise ValueError(f"colors: need {n_lines} colours, got {len(colors)}")
    labels = list(uav_labels) if uav_labels is not None else [f"UAV {n}" for n in range(n_lines)]
    handles = []

    if show_shadow:
        count = shadow_levels(scenario)
        gray = shadow_gray(count, scenario.n_users)  # [W, H]
        img = np.repeat(gray.T[:, :, None], 3, axis=2)  # imshow wants rows = y
        ax.imshow(img, origin="lower", extent=(0, W, 0, H), interpolation="nearest", zorder=0, vmin=0, vmax=1)
        if scenario.n_users == 1:
            handles.append(Patch(facecolor=str(SHADOW_ONE), edgecolor="0.5", label="shadowed"))
        else:
            handles.append(Patch(facecolor=str(SHADOW_ONE), edgecolor="0.5", label="shadowed for 1 user"))
            every = "both" if scenario.n_users == 2 else f"all {scenario.n_users}"
            handles.append(Patch(facecolor=str(SHADOW_ALL), edgecolor="0.5", label=f"shadowed for {every} users"))
    if show_grid:
        ax.set_xticks(np.arange(0, W + 1), minor=True)
        ax.set_yticks(np.arange(0, H + 1), minor=True)
        ax.grid(which="minor", color="0.85", linewidth=0.5, zorder=1)
        ax.tick_params(which="minor", length=0)
    blocking = False
    for x0, y0, x1, y1, h in scenario.obstacles:
        tall = h >= scenario.altitude
        blocking |= tall
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, zorder=2, linewidth=1.0, edgecolor="black",
                               facecolor=OBSTACLE_COLOR if tall else "none", hatch="///" if tall else "..."))
    if len(scenario.obstacles):
        handles.append(Patch(facecolor=OBSTACLE_COLOR if blocking else "none", edgecolor="black",
                             hatch="///" if blocking else "...", label="obstacle"))
    users = scenario.users
    ax.plot(users[:, 0], users[:, 1], linestyle="none", marker="^", markersize=9, color=USER_COLOR,
            markeredgecolor="white", zorder=5)
    handles.append(Line2D([], [], linestyle="none", marker="^", color=USER_COLOR, label="user"))
    if label_users:
        for k, (ux, uy) in enumerate(users):
            ax.annotate(str(k + 1), (ux, uy), xytext=(4, 4), textcoords="offset points", fontsize=8,
                        color=USER_COLOR, zorder=5)
    if show_landing:
        for n, (lx, ly) in enumerate(scenario.landing):
            ax.add_patch(Rectangle((lx + 0.1, ly + 0.1), 0.8, 0.8, fill=False, linewidth=2.0,
                                   edgecolor=colors[n], zorder=3))
        handles.append(Patch(facecolor="none", edgecolor="black", linewidth=2.0, label="start / landing"))
    for n, cells in enumerate(trajs):
        if len(cells) == 0:
            continue
        c = colors[n]
        xs = cells[:, 0] + 0.5
        ys = cells[:, 1] + 0.5
        ax.plot(xs, ys, color=c, linewidth=linewidth, alpha=0.9, zorder=4, solid_capstyle="round",
                gid=f"trajectory {n}")
        # the arrow shows the direction of the last move that changed the cell
        moved = np.flatnonzero((np.diff(xs) != 0) | (np.diff(ys) != 0))
        if len(moved):
            i = moved[-1]
            ax.annotate("", xy=(xs[i + 1], ys[i + 1]), xytext=(xs[i], ys[i]), zorder=6,
                        arrowprops=dict(arrowstyle="-|>", color=c, linewidth=linewidth, mutation_scale=14))
        ax.plot(xs[-1:], ys[-1:], marker="o", markersize=7, color=c, markeredgecolor="black", zorder=6)
        handles.append(Line2D([], [], color=c, linewidth=linewidth, marker="o", markeredgecolor="black",
                              label=labels[n] if n < len(labels) else f"UAV {n}"))
    ax.set_xlim(0, W)
    ax.set_ylim(0, H)
    ax.set_aspect("equal")
    ax.set_xlabel("x [cells]")
    ax.set_ylabel("y [cells]")
    if title is not None:
        ax.set_title(title)
    if legend:
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False)
    return ax


def _interactive_backend() -> bool:
    import matplotlib
    from matplotlib.backends import BackendFilter, backend_registry

    backend = matplotlib.get_backend().lower()
    return backend in backend_registry.list_builtin(BackendFilter.INTERACTIVE) or "inline" in backend


class FrameRenderer:
    """One figure, redrawn per frame: an off-screen Agg canvas ("rgb_array") or a pyplot window
    ("human"). Without an interactive matplotlib backend (e.g. MPLBACKEND=Agg, headless), human
    mode draws off-screen and warns once instead of failing."""

    def __init__(self, scenario, mode: str, fps: float = 10.0, figsize=(7.2, 4.8), dpi: int = 80):
        self.scenario = scenario
        self.mode = mode
        self.fps = fps
        self._shown = False
        if mode == "human":
            import matplotlib.pyplot as plt

            self._plt = plt
            self.fig = plt.figure(figsize=figsize, dpi=dpi)
            self._window = _interactive_backend()
            if not self._window:
                warnings.warn("render_mode='human': matplotlib has no interactive backend "
                              f"({__import__('matplotlib').get_backend()}); no window is shown", stacklevel=3)
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            self._plt = None
            self.fig = Figure(figsize=figsize, dpi=dpi)
            FigureCanvasAgg(self.fig)
        # a fixed frame (no layout engine: the same pixels every frame, and faster): the map on the
        # left, the legend that draw_map puts to its right in the remaining third
        self.ax = self.fig.add_axes((0.08, 0.1, 0.6, 0.82))
        self.ax.set_anchor("W")

    def draw(self, trajectories, title: str | None = None):
        """Redraw the frame; returns an RGB uint8 array [height, width, 3] in rgb_array mode, else None."""
        self.ax.clear()
        draw_map(self.ax, self.scenario, trajectories, title=title)
        if self.mode == "human":
            if self._window:
                if not self._shown:
                    self._plt.show(block=False)
                    self._shown = True
                self.fig.canvas.draw_idle()
                self._plt.pause(1.0 / self.fps)
            else:
                self.fig.canvas.draw()
            return None
        self.fig.canvas.draw()
        return np.asarray(self.fig.canvas.buffer_rgba())[:, :, :3].copy()

    def close(self):
        if self._plt is not None:
            self._plt.close(self.fig)
        self.fig = None


class FlightRenderer:
    """What render() and close() of both env faces do: open a `FrameRenderer` on first use and draw
    the flight so far (before the first reset: the UAVs on their landing cells)."""

    def __init__(self, scenario, mode: str, fps: float):
        self.scenario, self.mode, self.fps = scenario, mode, fps
        self._frames = None

    def draw(self, cells: np.ndarray, t: int, started: bool):
        """cells: [T + 1, N, 2], filled up to index t."""
        if self._frames is None:
            self._frames = FrameRenderer(self.scenario, self.mode, fps=self.fps)
        shown = cells[: t + 1] if started else self.scenario.landing[None]
        return self._frames.draw(shown, title=f"t = {t if started else 0} / {self.scenario.flight_time}")

    def close(self):
        if self._frames is not None:
            self._frames.close()
            self._frames = None
