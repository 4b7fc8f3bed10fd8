"""One colour per set, shared by the rerun view and the report's PNGs.

Twenty hues chosen to be told apart on both the viewer's dark and matplotlib's white
background (no near-black, near-white or pale tints); sets beyond twenty step round the hue
circle by the golden angle. A set keeps its colour in every panel and every plot.
"""

from __future__ import annotations

import colorsys

SET_COLORS: tuple[tuple[int, int, int], ...] = (
    (230, 25, 75),  # red
    (60, 180, 75),  # green
    (255, 200, 25),  # yellow
    (67, 99, 216),  # blue
    (245, 130, 49),  # orange
    (145, 30, 180),  # purple
    (66, 212, 244),  # cyan
    (240, 50, 230),  # magenta
    (150, 200, 40),  # lime
    (250, 140, 170),  # pink
    (70, 153, 144),  # teal
    (170, 140, 255),  # lavender
    (154, 99, 36),  # brown
    (100, 140, 0),  # olive
    (170, 30, 30),  # maroon
    (100, 230, 170),  # mint
    (110, 110, 110),  # grey
    (255, 165, 120),  # apricot
    (40, 60, 150),  # navy
    (200, 200, 90),  # khaki
)
SETPOINT_COLOR = (150, 150, 150)


def set_color(set_id: int) -> tuple[int, int, int]:
    """RGB 0-255 of a set (stable: the same id always gets the same colour)."""
    if 0 <= set_id < len(SET_COLORS):
        return SET_COLORS[set_id]
    h = (set_id * 0.618033988749895) % 1.0
    r, g, b = colorsys.hsv_to_rgb(h, 0.75, 0.9)
    return (int(r * 255), int(g * 255), int(b * 255))


def set_color_mpl(set_id: int) -> tuple[float, float, float]:
    """The same colour as matplotlib wants it (0-1 floats)."""
    r, g, b = set_color(set_id)
    return (r / 255, g / 255, b / 255)
