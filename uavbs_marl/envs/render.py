"""Drawing the scenario map (as in the paper's Fig. 2) and the UAVs' trajectories, with matplotlib.

`draw_map` draws onto any matplotlib Axes, so the environments' ``render()`` and the training
figures share one picture of the world. `FrameRenderer` is what the environments use: it keeps one
off-screen figure (or one window, in human mode) and redraws it per frame.

Coordinates are the scenario's: cell (i, j) is the square [i, i+1] x [j, j+1], x to the right and y
upwards, users and obstacles in grid units. A trajectory is a sequence of cells; it is drawn through
the cell centres.

Moving users (`Scenario.moving`) are drawn where they are at a step t, with their routes; a scenario
whose users stand is drawn as before routes existed, pixel for pixel, whatever t.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np

from ..validation import check_int
from .shadow import shadow_map

# Gray of a cell shadowed for one user and for all users (1 = white); several users in between.
SHADOW_ONE = 0.84
SHADOW_ALL = 0.58
OBSTACLE_COLOR = "0.25"
USER_COLOR = "black"
# Routes in the users' (black) colour family, lighter and dashed so they read as paths, not as the
# grid or a UAV's trajectory.
ROUTE_COLOR = "0.3"


def check_step(scenario, t, name: str = "t") -> int | None:
    """`t` as a step of the flight: None (the start) or an integer in [0, T]; else a ConfigError."""
    if t is None:
        return None
    return check_int(name, t, 0, scenario.flight_time)


def user_positions_at(scenario, t: int | None = None) -> np.ndarray:
    """float [K, 2]: where the users are at step t (None: the start, i.e. `scenario.users`)."""
    t = check_step(scenario, t)
    if t is None or not scenario.moving:
        return scenario.users
    return scenario.user_positions()[t]


def shadow_levels(scenario, t: int | None = None) -> np.ndarray:
    """int [width, height]: for how many users each cell is shadowed (0..K), the users where they are
    at step t (line of sight tested exactly, as for the rates)."""
    t = check_step(scenario, t)
    if t is None or not scenario.moving:
        return scenario.shadow_map().sum(axis=0)
    users = scenario.user_positions()[t]
    return shadow_map(scenario.width, scenario.height, scenario.cell_size, scenario.altitude, users,
                      scenario.obstacles).sum(axis=0)


def default_marks(scenario, n: int = 3) -> tuple[int, ...]:
    """n steps spread over the flight (T/4, T/2, 3T/4 for n = 3), at which trajectory pictures of moving
    users mark where the users and the UAVs are."""
    T = scenario.flight_time
    return tuple(sorted({int(round(T * (i + 1) / (n + 1))) for i in range(n)}))


def route_polyline(scenario, k: int) -> np.ndarray:
    """float [P, 2]: the path user k walks: its start, its waypoints and, for route_end "loop", the
    closing segment back to the start (empty [0, 2] for a user who stands)."""
    route = scenario.routes[k] if scenario.moving and k < len(scenario.routes) else []
    if not len(route):
        return np.zeros((0, 2))
    pts = [scenario.users[k][None], np.asarray(route, dtype=np.float64)]
    if scenario.route_end == "loop":
        pts.append(scenario.users[k][None])
    return np.vstack(pts)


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
    t: int | None = None,
    marks: Sequence[int] = (),
    show_routes: bool = True,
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
        t: the step whose user positions are drawn, in [0, T]; None: the start (the same as 0).
        marks: steps in [0, T] at which the users' and the UAVs' positions are marked.
        show_routes: draw the moving users' routes.

    Returns:
        `ax`, with equal aspect and limits [0, width] x [0, height].
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Rectangle

    W, H = scenario.width, scenario.height
    t = check_step(scenario, t)
    marks = [check_step(scenario, s, f"marks[{i}]") for i, s in enumerate(marks)]
    trajs = _as_trajectories(trajectories)
    n_lines = max(len(trajs), scenario.n_uavs if show_landing else 0)
    colors = list(colors) if colors is not None else uav_colors(n_lines)
    if len(colors) < n_lines:
        raise ValueError(f"colors: need {n_lines} colours, got {len(colors)}")
    labels = list(uav_labels) if uav_labels is not None else [f"UAV {n}" for n in range(n_lines)]
    handles = []

    if show_shadow:
        count = shadow_levels(scenario, t)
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
    users = user_positions_at(scenario, t)
    ax.plot(users[:, 0], users[:, 1], linestyle="none", marker="^", markersize=9, color=USER_COLOR,
            markeredgecolor="white", zorder=5, gid="users")
    handles.append(Line2D([], [], linestyle="none", marker="^", color=USER_COLOR, label="user"))
    if show_routes and scenario.moving:
        handles += _draw_routes(ax, scenario)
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
    if marks:
        handles += _draw_marks(ax, scenario, trajs, colors, marks)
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


def _draw_routes(ax, scenario) -> list:
    """The moving users' routes (see `draw_map`); returns the legend handles."""
    from matplotlib.lines import Line2D

    for k in range(scenario.n_users):
        path = route_polyline(scenario, k)
        if not len(path):
            continue
        ax.plot(path[:, 0], path[:, 1], color=ROUTE_COLOR, linewidth=1.0, linestyle=(0, (4, 2)), zorder=3.5,
                gid=f"route {k}")
        ax.plot(path[:1, 0], path[:1, 1], linestyle="none", marker="^", markersize=9, color=USER_COLOR,
                alpha=0.3, markeredgecolor="none", zorder=3.6, gid=f"route {k} start")
        seg = next((i for i in range(len(path) - 1) if np.any(path[i + 1] != path[i])), None)
        if seg is not None:  # the walking direction, halfway along the first segment
            a, b = path[seg], path[seg + 1]
            ax.annotate("", xy=a + 0.6 * (b - a), xytext=a + 0.4 * (b - a), zorder=3.6,
                        arrowprops=dict(arrowstyle="-|>", color=ROUTE_COLOR, linewidth=1.0, mutation_scale=10))
        if scenario.route_end == "bounce":
            ax.plot(path[-1:, 0], path[-1:, 1], linestyle="none", marker="o", markersize=6, markerfacecolor="white",
                    markeredgecolor=ROUTE_COLOR, markeredgewidth=1.0, zorder=3.6, gid=f"route {k} turn")
    end = "turns back at o" if scenario.route_end == "bounce" else "loops back to its start"
    return [Line2D([], [], color=ROUTE_COLOR, linewidth=1.0, linestyle=(0, (4, 2)), label=f"user route ({end})")]


def _draw_marks(ax, scenario, trajs, colors, marks) -> list:
    """Users' positions and UAVs' cells at the steps `marks`, labelled with the step; legend handles."""
    from matplotlib.lines import Line2D

    handles = []
    text = dict(textcoords="offset points", xytext=(3, -9), fontsize=7, zorder=6)
    positions = scenario.user_positions()
    for s in marks:
        if scenario.moving:
            p = positions[s]
            ax.plot(p[:, 0], p[:, 1], linestyle="none", marker="^", markersize=6, markerfacecolor="none",
                    markeredgecolor=USER_COLOR, markeredgewidth=0.9, zorder=5, gid=f"users at {s}")
            for ux, uy in p:
                ax.annotate(str(s), (ux, uy), color=USER_COLOR, **text)
        for n, cells in enumerate(trajs):
            if s < len(cells):
                x, y = cells[s] + 0.5
                ax.plot([x], [y], linestyle="none", marker="s", markersize=5, color=colors[n],
                        markeredgecolor="black", markeredgewidth=0.6, zorder=6, gid=f"trajectory {n} at {s}")
                ax.annotate(str(s), (x, y), color=colors[n], **text)
    steps = ", ".join(map(str, marks))
    if scenario.moving:
        handles.append(Line2D([], [], linestyle="none", marker="^", markerfacecolor="none", markeredgecolor=USER_COLOR,
                              label=f"user at t = {steps}"))
    if trajs:
        handles.append(Line2D([], [], linestyle="none", marker="s", color="0.6", markeredgecolor="black",
                              label=f"UAV at t = {steps}"))
    return handles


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

    def draw(self, trajectories, title: str | None = None, t: int | None = None):
        """Redraw the frame (the users where they are at step t); returns an RGB uint8 array
        [height, width, 3] in rgb_array mode, else None."""
        self.ax.clear()
        draw_map(self.ax, self.scenario, trajectories, title=title, t=t)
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
        """cells: [T + 1, N, 2], filled up to index t; the users are drawn where they are at t."""
        if self._frames is None:
            self._frames = FrameRenderer(self.scenario, self.mode, fps=self.fps)
        shown = cells[: t + 1] if started else self.scenario.landing[None]
        step = t if started else 0
        return self._frames.draw(shown, title=f"t = {step} / {self.scenario.flight_time}", t=step)

    def close(self):
        if self._frames is not None:
            self._frames.close()
            self._frames = None
