"""Pictures of object fetching: the camera's view, the scene from above, one figure per episode (docs/fetching.md).

matplotlib is imported inside the drawing functions only, so the model never needs it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from selflearn.envs.fetch.camera import EYE, IMAGE
from selflearn.envs.fetch.geometry import world_parts
from selflearn.envs.fetch.likelihood import split_observation
from selflearn.envs.fetch.scene import (FAILURE_NAMES, FALLEN, GOAL_C, GOAL_HALF, SHELF_X0, SHELF_X1, SHELF_Y,
                                        global_fields, objects)


def describe_action(a: np.ndarray) -> str:
    """An action as a picture title: PICK(x, y) or PLACE(x, y, dyaw)."""
    if a[0] >= 0.5:
        return f"PLACE({a[1]:.3f}, {a[2]:.3f}, {math.degrees(a[3]):+.0f} deg)"
    return f"PICK({a[1]:.3f}, {a[2]:.3f})"


def object_colour(k: int) -> tuple[float, float, float]:
    """Object k's colour in every picture: the target red, the others shades of blue."""
    if k == 0:
        return (0.85, 0.2, 0.2)
    return ((0.2, 0.45, 0.9), (0.15, 0.6, 0.6), (0.45, 0.3, 0.8))[(k - 1) % 3]


def draw_top(ax: Any, s: np.ndarray, title: str = "") -> None:
    """The scene from above, as the camera would see it from overhead: across = -y (left is +y, as in the
    camera image), up = x (away from the camera). Shelf grey, goal square green, target red, others blue."""
    from matplotlib.patches import Circle, Polygon, Rectangle

    s = np.asarray(s)
    O, G = objects(s), global_fields(s)
    uv = lambda x, y: (-y, x)  # noqa: E731 - world (x, y) to the plot's (across, up)
    ax.add_patch(Rectangle(uv(SHELF_X0, SHELF_Y), 2 * SHELF_Y, SHELF_X1 - SHELF_X0, color="0.85"))
    ax.add_patch(Rectangle(uv(GOAL_C[0] - GOAL_HALF, GOAL_C[1] + GOAL_HALF), 2 * GOAL_HALF, 2 * GOAL_HALF,
                           color="tab:green", alpha=0.3))
    ax.plot(*uv(EYE[0], EYE[1]), "k^", ms=5)
    P = world_parts(O[None])
    notes = []
    for k in range(len(O)):
        colour = object_colour(k)
        if k == int(G[0]):
            notes.append(f"holding {'target' if k == 0 else f'object {k}'}")
            continue
        alpha = 0.25 if O[k, FALLEN] > 0.5 else 0.8
        for j in range(2):
            if not P["valid"][0, k, j]:
                continue
            cx, cy, c, sn, hx, hy = (P[key][0, k, j] for key in ("cx", "cy", "c", "s", "hx", "hy"))
            if P["cyl"][0, k, j]:
                ax.add_patch(Circle(uv(cx, cy), hx, color=colour, alpha=alpha))
            else:
                corners = [uv(cx + c * u * hx - sn * v * hy, cy + sn * u * hx + c * v * hy)
                           for u, v in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
                ax.add_patch(Polygon(corners, color=colour, alpha=alpha))
        if O[k, FALLEN] > 0.5:
            notes.append(f"object {k} fell")
    ax.set_xlim(-0.45, 0.45)
    ax.set_ylim(0.0, 0.85)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title + ("\n" + ", ".join(notes) if notes else ""), fontsize=7)


def draw_camera(ax: Any, o: np.ndarray, size: int = IMAGE, title: str = "") -> None:
    """The camera's view: depth (grey, near = bright) with the segmentation (target red, others blue)."""
    depth, seg, flag = split_observation(o, size)
    d = depth.reshape(size, size)
    g = seg.reshape(size, size)
    near = np.clip((1.2 - d) / 1.1, 0, 1)
    rgb = np.stack([near, near, near], -1)
    for k in np.unique(g[g > 0]).astype(int):
        rgb[g == k] = object_colour(k - 1)
    ax.imshow(rgb, interpolation="nearest")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title + (" (holding)" if flag > 0.5 else ""), fontsize=7)


def plot_episode(episode: Any, path, title: str | None = None, size: int = IMAGE):
    """One column per step of an episode: the camera's depth + segmentation above, the scene from above
    below (the true state: MuJoCo's when it was the world), the action taken in the title."""
    from selflearn.core.figures import new_figure, save_figure

    T = len(episode.actions)
    cols = T + 1
    fig, axes = new_figure(2, cols, size=(2.0 * cols, 4.4), squeeze=False)
    for t in range(cols):
        what = "start" if t == 0 else f"{t}: {describe_action(episode.actions[t - 1])}"
        draw_camera(axes[0, t], episode.observations[t], size, what)
        draw_top(axes[1, t], episode.states[t])
    outcome = ("success" if episode.success else f"failure ({FAILURE_NAMES[int(global_fields(episode.states[-1])[2])]})")
    axes[0, 0].set_ylabel("camera", fontsize=8)
    axes[1, 0].set_ylabel("from above", fontsize=8)
    fig.suptitle(f"{title} [{outcome}]" if title else f"seed {episode.seed}: {outcome} after {T} actions", fontsize=9)
    return save_figure(fig, path)
