"""``rgb_array`` rendering of the lane-following env with matplotlib's headless Agg canvas.

A frame shows the top view (road centreline and edges, the car's track, the car, the preview
points P_k(τ_j) on the centreline) and live traces of the lateral offset and the steering-wheel
angle. The figure is built once and redrawn per frame.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Polygon

from ..road import Road

CAR_LENGTH = 4.5  # m (drawing only)
CAR_WIDTH = 1.8  # m
TRACE_WINDOW = 20.0  # s of live traces
# history columns: the env's INFO keys followed by the applied steering-wheel angle
_T, _S, _U, _Y = 0, 1, 2, 3
_X, _YY, _PSI = 7, 8, 9
_DSW = 13


class Renderer:
    """Draws frames of (road, history) into an RGB array of shape (height, width, 3)."""

    def __init__(self, width: int = 640, height: int = 480, dpi: int = 80) -> None:
        self.fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
        self.canvas = FigureCanvasAgg(self.fig)
        gs = self.fig.add_gridspec(3, 1, height_ratios=[2.4, 1, 1], hspace=0.45,
                                   left=0.11, right=0.97, top=0.95, bottom=0.08)
        self.ax_top = self.fig.add_subplot(gs[0])
        self.ax_y = self.fig.add_subplot(gs[1])
        self.ax_d = self.fig.add_subplot(gs[2], sharex=self.ax_y)

    def close(self) -> None:
        self.fig.clear()

    def frame(self, road: Road, hist: np.ndarray, settings: Any) -> np.ndarray:
        hist = np.atleast_2d(hist)
        cur = hist[-1]
        s, u = float(cur[_S]), float(cur[_U])
        X, Y, psi = float(cur[_X]), float(cur[_YY]), float(cur[_PSI])
        hw = settings.half_width
        grid = settings.preview
        ahead = u * grid.horizon + 10.0
        lo, hi = max(s - 25.0, 0.0), min(s + ahead, road.length)
        sg = np.linspace(lo, hi, 300)
        cx, cy = road.position(sg)
        th = road.heading(sg)
        nx, ny = -np.sin(th), np.cos(th)

        ax = self.ax_top
        ax.clear()
        ax.fill(np.concatenate((cx + hw * nx, (cx - hw * nx)[::-1])),
                np.concatenate((cy + hw * ny, (cy - hw * ny)[::-1])), color="0.88", lw=0)
        ax.plot(cx + hw * nx, cy + hw * ny, color="0.3", lw=1.0)
        ax.plot(cx - hw * nx, cy - hw * ny, color="0.3", lw=1.0)
        ax.plot(cx, cy, color="0.55", lw=0.8, ls=(0, (6, 4)))
        ax.plot(hist[:, _X], hist[:, _YY], color="tab:blue", lw=1.2, label="track")
        px, py = road.position(s + u * grid.taus)
        ax.plot(px, py, ".", color="tab:orange", ms=3, label="preview P(τ)")
        c, sn = math.cos(psi), math.sin(psi)
        hl, hwc = CAR_LENGTH / 2, CAR_WIDTH / 2
        corners = np.array([[hl, hwc], [hl, -hwc], [-hl, -hwc], [-hl, hwc]])
        rot = np.array([[c, -sn], [sn, c]])
        pts = corners @ rot.T + (X, Y)
        ax.add_patch(Polygon(pts, closed=True, color="tab:red", zorder=5))
        # equal scale on both axes: fit the window to the axes' pixel aspect ratio
        box = ax.get_position()
        fw, fh = self.fig.get_size_inches()
        ratio = (box.height * fh) / (box.width * fw)
        mx, my = 0.5 * (cx.min() + cx.max()), 0.5 * (cy.min() + cy.max())
        half_x = 0.5 * max(cx.max() - cx.min(), (cy.max() - cy.min()) / ratio) + 2 * hw
        ax.set_xlim(mx - half_x, mx + half_x)
        ax.set_ylim(my - half_x * ratio, my + half_x * ratio)
        ax.set_title(f"t = {cur[_T]:.2f} s   s = {s:.1f} m   u = {u:.1f} m/s   "
                     f"y = {cur[_Y]:+.3f} m", fontsize=9)
        ax.tick_params(labelsize=7)
        ax.legend(loc="upper left", fontsize=7, frameon=False)

        t = hist[:, _T]
        keep = t >= t[-1] - TRACE_WINDOW
        for axis, col, label, scale in ((self.ax_y, _Y, "y [m]", 1.0),
                                        (self.ax_d, _DSW, "δ_sw [deg]", 180.0 / math.pi)):
            axis.clear()
            axis.plot(t[keep], hist[keep, col] * scale, color="tab:blue", lw=1.0)
            axis.set_ylabel(label, fontsize=8)
            axis.tick_params(labelsize=7)
            axis.grid(alpha=0.3)
        self.ax_d.set_xlabel("t [s]", fontsize=8)
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()
