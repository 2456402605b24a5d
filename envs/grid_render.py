"""Rendering helpers shared by the grid worlds (text view and RGB array).

Both take a small description of one environment's grid: a 2-D array of cell labels for the
text view, and a 2-D array of colours for the image. The environments build those from their
state; nothing here knows about a particular game.
"""
from __future__ import annotations

import numpy as np

# Named colours (RGB uint8) used by the grid worlds.
COLORS = {
    "background": (235, 235, 235),
    "outside": (60, 60, 60),
    "road": (200, 200, 200),
    "grid_line": (170, 170, 170),
    "predator": (40, 90, 200),
    "prey": (220, 60, 40),
    "predator_on_prey": (150, 50, 180),
    "car": (40, 150, 60),
    "car_brake": (230, 170, 30),
    "collision": (220, 30, 30),
}


def text_grid(labels: np.ndarray, width: int = 3) -> str:
    """Join a 2-D array of cell labels (str) into a multi-line string, each cell centred in
    ``width`` characters."""
    if labels.ndim != 2:
        raise ValueError(f"labels: expected a 2-D array, got shape {labels.shape}")
    return "\n".join("".join(str(cell).center(width) for cell in row) for row in labels)


def rgb_grid(colors: np.ndarray, cell_px: int = 16, line: bool = True) -> np.ndarray:
    """Upscale an [H, W, 3] uint8 colour grid to an [H * cell_px, W * cell_px, 3] image, with a
    one-pixel grid line at the top and left of every cell when ``line`` is true."""
    if colors.ndim != 3 or colors.shape[-1] != 3:
        raise ValueError(f"colors: expected shape [H, W, 3], got {colors.shape}")
    if cell_px < 2:
        raise ValueError(f"cell_px: expected an int >= 2, got {cell_px}")
    img = np.repeat(np.repeat(colors.astype(np.uint8), cell_px, axis=0), cell_px, axis=1)
    if line:
        img[::cell_px, :, :] = COLORS["grid_line"]
        img[:, ::cell_px, :] = COLORS["grid_line"]
    return img


def color_array(shape: tuple[int, int], name: str = "background") -> np.ndarray:
    """An [H, W, 3] uint8 array filled with the named colour."""
    return np.broadcast_to(np.array(COLORS[name], dtype=np.uint8), (*shape, 3)).copy()
