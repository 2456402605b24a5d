"""Drawing the 3-vs-2 soccer pitch from above: an RGB array (for GIFs) and a text view.

Both take one environment's state as a dict: ``pos`` [6, 2] (own keeper, attackers 0-2,
keeper, defender), ``ball`` [3], ``owner`` (player slot or -1), ``t`` (step) and ``facing``
[6, 2]. Pure numpy, no plotting library.
"""
from __future__ import annotations

import numpy as np

COLORS = {
    "grass": (46, 125, 50),
    "grass_stripe": (56, 142, 60),
    "line": (235, 235, 235),
    "goal": (250, 250, 250),
    "attacker": (250, 200, 30),
    "own_keeper": (250, 140, 30),
    "keeper": (150, 60, 190),
    "defender": (210, 40, 40),
    "ball": (255, 255, 255),
    "shadow": (20, 60, 20),
    "outline": (20, 20, 20),
}
_MARGIN = 0.06      # pitch units around the lines


def _disc(img, cx, cy, r, color):
    h, w, _ = img.shape
    x0, x1 = max(int(cx - r - 1), 0), min(int(cx + r + 2), w)
    y0, y1 = max(int(cy - r - 1), 0), min(int(cy + r + 2), h)
    if x0 >= x1 or y0 >= y1:
        return
    yy, xx = np.mgrid[y0:y1, x0:x1]
    mask = (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r
    img[y0:y1, x0:x1][mask] = color


def _rect(img, x0, y0, x1, y1, color, width=1):
    """Outline of an axis-aligned rectangle (pixel coordinates)."""
    x0, x1 = sorted((int(round(x0)), int(round(x1))))
    y0, y1 = sorted((int(round(y0)), int(round(y1))))
    img[y0:y0 + width, x0:x1 + 1] = color
    img[y1 - width + 1:y1 + 1, x0:x1 + 1] = color
    img[y0:y1 + 1, x0:x0 + width] = color
    img[y0:y1 + 1, x1 - width + 1:x1 + 1] = color


def render_rgb(state: dict, scale: int = 160) -> np.ndarray:
    """The whole pitch from above, ``scale`` pixels per pitch unit. Returns [H, W, 3] uint8."""
    W = int(round((2 + 2 * _MARGIN) * scale))
    H = int(round((0.84 + 2 * _MARGIN) * scale))

    def px(x, y):
        return (x + 1 + _MARGIN) * scale, (y + 0.42 + _MARGIN) * scale

    img = np.empty((H, W, 3), np.uint8)
    img[:] = COLORS["grass"]
    stripe = (np.arange(W) // max(scale // 8, 1)) % 2 == 1          # mowing stripes
    img[:, stripe] = COLORS["grass_stripe"]
    line = COLORS["line"]
    lw = max(scale // 80, 1)
    _rect(img, *px(-1, -0.42), *px(1, 0.42), line, lw)
    cx, _ = px(0, 0)
    img[int(px(0, -0.42)[1]):int(px(0, 0.42)[1]) + 1, int(cx):int(cx) + lw] = line
    yy, xx = np.mgrid[0:H, 0:W]
    ccx, ccy = px(0, 0)
    ring = np.abs(np.hypot(xx - ccx, yy - ccy) - 0.17 * scale) < lw * 0.7
    img[ring] = line
    for side in (-1, 1):                                              # penalty boxes and goals
        _rect(img, *px(side * 1.0, -0.24), *px(side * 0.7, 0.24), line, lw)
        _rect(img, *px(side * 1.0, -0.1), *px(side * 0.9, 0.1), line, lw)
        gx0, gy0 = px(side * 1.0, -0.044)
        gx1, gy1 = px(side * (1.0 + _MARGIN * 0.6), 0.044)
        _rect(img, gx0, gy0, gx1, gy1, COLORS["goal"], max(lw, 2))

    r = max(0.016 * scale, 2.5)
    kinds = ["own_keeper", "attacker", "attacker", "attacker", "keeper", "defender"]
    for i, kind in enumerate(kinds):
        x, y = px(*state["pos"][i])
        _disc(img, x, y, r + 1, COLORS["outline"])
        _disc(img, x, y, r, COLORS[kind])
        fx, fy = state["facing"][i]
        _disc(img, x + fx * r * 0.6, y + fy * r * 0.6, max(r * 0.3, 1), COLORS["outline"])
    bx, by, bz = state["ball"]
    sx, sy = px(bx, by)
    _disc(img, sx, sy, max(r * 0.5, 1.5), COLORS["shadow"])            # shadow on the grass
    _disc(img, sx, sy - bz * scale * 2.0, max(r * 0.55, 1.5), COLORS["ball"])
    return img


def render_ansi(state: dict, cols: int = 61, rows: int = 15) -> str:
    """A character map of the pitch: ``1 2 3`` attackers, ``D`` defender, ``K`` keeper,
    ``k`` own keeper, ``o`` ball (``*`` when lofted), ``]`` / ``[`` goals."""
    grid = np.full((rows, cols), " ", dtype="<U1")
    grid[0, :] = grid[-1, :] = "-"
    grid[:, 0] = grid[:, -1] = "|"
    grid[:, cols // 2] = ":"

    def cell(x, y):
        c = int(round((x + 1) / 2 * (cols - 1)))
        r = int(round((y + 0.42) / 0.84 * (rows - 1)))
        return min(max(r, 0), rows - 1), min(max(c, 0), cols - 1)

    for side, ch in ((-1, "["), (1, "]")):
        for y in np.linspace(-0.04, 0.04, 3):
            grid[cell(side, y)] = ch
    bx, by, bz = state["ball"]
    grid[cell(bx, by)] = "*" if bz > 0.005 else "o"
    for i, ch in enumerate("k123KD"):
        grid[cell(*state["pos"][i])] = ch
    owner = state["owner"]
    names = {-1: "free", 0: "own keeper", 1: "attacker 0", 2: "attacker 1", 3: "attacker 2",
             4: "keeper", 5: "defender"}
    header = f"step {state['t']}  ball ({bx:+.2f}, {by:+.2f}, {bz:.2f})  owner: {names[owner]}"
    return header + "\n" + "\n".join("".join(r) for r in grid)
