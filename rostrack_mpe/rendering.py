"""Top-down pictures of the tracking world, drawn with pygame-ce.

``TrackingRenderer`` is what ``TrackingParallelEnv`` uses for ``render_mode="rgb_array"`` and
``"human"``. It draws row 0 of a ``TrackingWorld``:

- a camera (``view``): ``"fixed"`` (the default, what the env uses) is the square ``[-h, h]^2`` km
  around ``view_centre_km``, with ``h = VIEW_HALF_WIDTH_KM`` (2 km) by default. Trackers start in
  ``[-1, 1]^2`` km and the episode ends once a tracker is ``d_max`` = 1.5 km from its target, so
  the default view holds every start and most of an episode. ``"follow"`` fits every frame to
  the trackers' last ``FOLLOW_TRAIL_STEPS`` positions and the targets, with a margin
  (``FOLLOW_MARGIN``), never closer than ``FOLLOW_MIN_HALF_WIDTH_KM`` and in steps of a quarter
  octave, so a 110 m loop fills most of the frame instead of 14 pixels of a 4 km view. Anything
  that leaves the view is pinned to its edge as a hollow marker;
- a grid, the initial area (``init_area_km``) as a faint square, and a scale bar in metres with
  its label (bottom left);
- per tracker (one colour each, ``TRACKER_COLOURS``): a fading trail of the episode, a ring where
  it started, a triangle pointing along its heading, and faint circles of the planar ranges it
  measured this step;
- per target (one colour each, ``TARGET_COLOURS``): the true position as a filled disc (and its
  path if it moves) and, once the estimator has one, the estimate as a cross in a darker shade
  joined to the truth by a thin line, its 95% covariance ellipse (``ELLIPSE_SIGMAS``) and, for a
  particle filter, up to ``MAX_DRAWN_PARTICLES`` of its particles as dots;
- the step count (of ``total_steps``, default the env's ``max_cycles``) and the estimation
  error of each target to 0.1 m (top left, ``status_lines``);
- a legend (top right, ``show_legend``): the marker shapes of vehicle, target, estimate and
  start, drawn in neutral ink since the colours tell the trackers and targets apart.

A frame is a pure function of the recorded trail and the world's current state: no randomness,
no clock, so the same seed and actions give the same frames. ``rgb_array`` is headless: it draws on
a plain ``pygame.Surface`` and initialises only ``pygame.font`` (neither display nor audio; when
fonts are unavailable a built-in bitmap font draws the labels). ``human`` opens one pygame window.

A renderer pickles (and deep-copies) as its arguments and its recorded trail, never its pygame
objects: the copy rebuilds its font and surfaces, and opens its own window at its first human
``render()``.
"""

from __future__ import annotations

import math
import os
from collections import deque
from typing import Any, NamedTuple

import numpy as np

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
import pygame  # noqa: E402  (after the prompt switch)

from rostrack_mpe.config import RENDER_MODES, TrackingConfig  # noqa: E402

VIEW_HALF_WIDTH_KM = 2.0  # default camera: [-2, 2]^2 km, holds d_max = 1.5 km around any start
VIEW_CENTRE_KM = (0.0, 0.0)
TRAIL_LENGTH = 1000  # default number of recorded positions kept per tracker (episodes are 200 steps)
HUMAN_FPS = 10.0  # frame-rate cap of the human window (the env's metadata["render_fps"])
VIEWS = ("fixed", "follow")
FOLLOW_TRAIL_STEPS = 30  # the follow camera fits this many recent tracker positions (a 110 m loop is ~23 steps)
FOLLOW_MARGIN = 0.35  # ... plus this fraction of their half-extent on every side
FOLLOW_MIN_HALF_WIDTH_KM = 0.1  # ... never closer than a 200 m wide view
LEGEND_MIN_SIZE_PX = 160  # smaller frames have no room for the legend

BACKGROUND = (236, 243, 250)
GRID = (214, 225, 238)
AXES = (196, 210, 228)
INIT_AREA = (170, 188, 212)
TEXT = (35, 38, 48)
OUTLINE = (35, 38, 48)
LEGEND_INK = (70, 74, 86)  # the legend's markers: shapes, not colours (those tell entities apart)
LEGEND_PANEL = (250, 252, 255)
# One colour per tracker / target (cycled beyond eight); no colour is in both lists.
TRACKER_COLOURS = (
    (31, 119, 180),
    (44, 160, 44),
    (148, 103, 189),
    (140, 86, 75),
    (23, 190, 207),
    (188, 189, 34),
    (100, 100, 100),
    (0, 0, 128),
)
TARGET_COLOURS = (
    (214, 39, 40),
    (255, 127, 14),
    (227, 119, 194),
    (204, 0, 102),
    (240, 180, 0),
    (150, 0, 0),
    (255, 90, 90),
    (200, 80, 0),
)
_NICE_LENGTHS_M = (10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10_000, 20_000, 50_000, 100_000)
_FADE_CHUNKS = 8
ELLIPSE_SIGMAS = math.sqrt(-2.0 * math.log(0.05))  # 2.45: the 95% contour of a 2-D Gaussian
MAX_DRAWN_PARTICLES = 400
_ELLIPSE_POINTS = 48
_MAX_PIXEL = 1.0e5  # far-away points are clamped here so pygame never sees huge coordinates


def tracker_colour(i: int) -> tuple[int, int, int]:
    return TRACKER_COLOURS[i % len(TRACKER_COLOURS)]


def target_colour(j: int) -> tuple[int, int, int]:
    return TARGET_COLOURS[j % len(TARGET_COLOURS)]


def estimate_colour(j: int) -> tuple[int, int, int]:
    """The estimate of target j: a darker shade of the target's colour."""
    return _blend((0, 0, 0), target_colour(j), 0.6)


def _blend(a: tuple[int, int, int], b: tuple[int, int, int], t: float) -> tuple[int, int, int]:
    """(1 - t) a + t b, rounded."""
    return tuple(int(round((1.0 - t) * x + t * y)) for x, y in zip(a, b))


class _Snapshot(NamedTuple):
    tracker_pos: np.ndarray  # [N, 2] km
    heading: np.ndarray  # [N] rad
    target_pos: np.ndarray  # [M, 2] km
    step_count: int
    ranges: np.ndarray  # [N, M] km, -1 if missing
    estimate: np.ndarray  # [M, 2] km
    has_estimate: np.ndarray  # [M] bool
    covariance: np.ndarray  # [M, 2, 2] km^2
    samples: np.ndarray | None  # [M, K, 2] km: particles to draw (particle filters), else None


def _snapshot(world: Any) -> _Snapshot:
    s, est = world.state, world.estimator
    samples = est.display_samples(0, MAX_DRAWN_PARTICLES)
    return _Snapshot(
        tracker_pos=np.array(s.tracker_pos[0], dtype=np.float64),
        heading=np.array(s.heading[0], dtype=np.float64),
        target_pos=np.array(s.target_pos[0], dtype=np.float64),
        step_count=int(s.step_count[0]),
        ranges=np.array(s.ranges[0], dtype=np.float64),
        estimate=np.array(est.position[0], dtype=np.float64),
        has_estimate=np.array(est.has_estimate[0], dtype=bool),
        covariance=np.array(est.covariance()[0], dtype=np.float64),
        samples=None if samples is None else np.array(samples, dtype=np.float64),
    )


class TrackingRenderer:
    """Draws row 0 of a ``TrackingWorld``; ``record`` after every reset and step, ``render`` on demand.

    ``view="fixed"``: ``view_half_width_km`` and ``view_centre_km`` fix the camera
    (``[c - h, c + h]^2`` km); ``view="follow"``: every frame is fitted to the action (see the
    module docstring) and those two are unused. ``trail_length`` caps the positions kept per
    tracker; ``human_fps`` caps the window's frame rate (``None``: no cap; never applied with SDL's
    dummy video driver, where nobody watches); ``total_steps`` is the step counter's denominator
    (default ``config.max_cycles``; a video of fewer steps passes its own); ``show_legend`` draws
    the legend (frames under ``LEGEND_MIN_SIZE_PX`` never have one).
    """

    def __init__(
        self,
        config: TrackingConfig,
        render_mode: str,
        view_half_width_km: float = VIEW_HALF_WIDTH_KM,
        view_centre_km: tuple[float, float] = VIEW_CENTRE_KM,
        trail_length: int = TRAIL_LENGTH,
        human_fps: float | None = HUMAN_FPS,
        show_ranges: bool = True,
        view: str = "fixed",
        total_steps: int | None = None,
        show_legend: bool = True,
    ):
        if render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode={render_mode!r} is invalid; allowed: {', '.join(RENDER_MODES)}")
        half = view_half_width_km
        if isinstance(half, bool) or not isinstance(half, (int, float)) or not math.isfinite(half) or half <= 0:
            raise ValueError(f"view_half_width_km={view_half_width_km!r} is invalid; allowed: a number > 0")
        if isinstance(trail_length, bool) or not isinstance(trail_length, int) or trail_length < 1:
            raise ValueError(f"trail_length={trail_length!r} is invalid; allowed: an integer >= 1")
        if view not in VIEWS:
            raise ValueError(f"view={view!r} is invalid; allowed: {', '.join(VIEWS)}")
        if total_steps is not None and (isinstance(total_steps, bool) or not isinstance(total_steps, int) or total_steps < 1):
            raise ValueError(f"total_steps={total_steps!r} is invalid; allowed: an integer >= 1 or None")
        self.config = config
        self.render_mode = render_mode
        self.size = config.render_size_px
        self.view_half_width_km = float(view_half_width_km)
        self.view_centre_km = (float(view_centre_km[0]), float(view_centre_km[1]))
        self.view = view
        self.total_steps = total_steps
        self.show_legend = bool(show_legend)
        self.human_fps = human_fps
        self.show_ranges = show_ranges
        self._trail: deque[np.ndarray] = deque(maxlen=trail_length)
        self._target_trail: deque[np.ndarray] = deque(maxlen=trail_length)
        self._last: _Snapshot | None = None
        unit = self.size / 512.0
        self._marker_px = max(3.0, 11.0 * unit)  # tracker triangle length
        self._target_radius = max(2, int(round(6.0 * unit)))
        self._cross_px = max(2.0, 6.0 * unit)
        self._line_px = max(1, int(round(2.0 * unit)))
        self._font = _load_font(max(10, int(round(18.0 * unit))))
        self._glyph_px = max(1, int(round(2.0 * unit)))
        self._text_cache: dict[str, pygame.Surface] = {}
        self._canvas = pygame.Surface((self.size, self.size))
        self._camera: tuple[float, float, float] | None = None  # (centre x, centre y, half width) km
        self._set_camera(self.view_centre_km, self.view_half_width_km)
        self._legend: pygame.Surface | None = None
        self.drawn_legend = False  # whether the last frame has the legend
        self._window: pygame.Surface | None = None
        self._clock: pygame.time.Clock | None = None

    # --- pickling: arguments and trail; the pygame objects (font, surfaces, window) are rebuilt
    def __getstate__(self) -> dict[str, Any]:
        return {
            "config": self.config,
            "render_mode": self.render_mode,
            "view_half_width_km": self.view_half_width_km,
            "view_centre_km": self.view_centre_km,
            "trail_length": self._trail.maxlen,
            "human_fps": self.human_fps,
            "show_ranges": self.show_ranges,
            "view": self.view,
            "total_steps": self.total_steps,
            "show_legend": self.show_legend,
            "trail": list(self._trail),
            "target_trail": list(self._target_trail),
            "last": self._last,
        }

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(
            state["config"], state["render_mode"], view_half_width_km=state["view_half_width_km"],
            view_centre_km=state["view_centre_km"], trail_length=state["trail_length"],
            human_fps=state["human_fps"], show_ranges=state["show_ranges"], view=state.get("view", "fixed"),
            total_steps=state.get("total_steps"), show_legend=state.get("show_legend", True),
        )  # fmt: skip
        self._trail.extend(state["trail"])
        self._target_trail.extend(state["target_trail"])
        self._last = state["last"]

    # --- the env's interface
    def reset(self) -> None:
        """Forget the trail (a new episode starts)."""
        self._trail.clear()
        self._target_trail.clear()
        self._last = None

    def record(self, world: Any) -> None:
        """Append row 0's current positions to the trail (call after every reset and step)."""
        snap = _snapshot(world)
        if self._last is not None and snap.step_count <= self._last.step_count:
            self.reset()  # the row was reset without ``reset()`` (e.g. a vector env's auto-reset)
        self._trail.append(snap.tracker_pos)
        self._target_trail.append(snap.target_pos)
        self._last = snap

    def render(self, world: Any = None) -> np.ndarray | None:
        """Draw the current frame: an [H, W, 3] uint8 array ("rgb_array") or the window ("human")."""
        if world is not None:
            snap = _snapshot(world)
        elif self._last is not None:
            snap = self._last
        else:
            raise ValueError("render() needs a world before anything was recorded")
        self._draw(snap)
        if self.render_mode == "rgb_array":
            return self.frame()
        self._show()
        return None

    def close(self) -> None:
        if self._window is not None:
            pygame.display.quit()
            self._window = None
            self._clock = None

    # --- helpers the tests (and users annotating frames) may use
    def to_pixels(self, points_km: np.ndarray) -> np.ndarray:
        """World km [..., 2] to pixel (column, row) floats [..., 2] in the current camera (the last
        drawn frame's, for ``view="follow"``); y points up in the picture."""
        p = np.asarray(points_km, dtype=np.float64)
        cx, cy, h = self._camera
        k = self.scale_px_per_km
        out = np.empty(p.shape)
        out[..., 0] = (p[..., 0] - cx + h) * k
        out[..., 1] = (cy + h - p[..., 1]) * k
        return np.clip(np.nan_to_num(out, nan=0.0), -_MAX_PIXEL, _MAX_PIXEL)

    def frame(self) -> np.ndarray:
        """The last drawn picture as a C-contiguous, writeable [H, W, 3] uint8 array."""
        raw = bytearray(pygame.image.tobytes(self._canvas, "RGB"))
        return np.frombuffer(raw, dtype=np.uint8).reshape(self.size, self.size, 3)

    @property
    def trail_length(self) -> int:
        """Positions currently in the trail."""
        return len(self._trail)

    @property
    def camera_km(self) -> tuple[float, float, float]:
        """The current camera: centre x, centre y and half width, km."""
        return self._camera

    def status_lines(self, snap: _Snapshot | None = None) -> list[str]:
        """The text drawn top left: the step count and each target's estimation error to 0.1 m."""
        snap = self._last if snap is None else snap
        if snap is None:
            return []
        total = self.config.max_cycles if self.total_steps is None else self.total_steps
        errors = np.hypot(*(snap.estimate - snap.target_pos).T) * 1000.0
        parts = [format_error_m(e) if known else "-" for e, known in zip(errors, snap.has_estimate)]
        return [f"step {snap.step_count}/{total}", "error " + ", ".join(parts)]

    # --- the camera
    def _set_camera(self, centre_km: tuple[float, float], half_width_km: float) -> None:
        camera = (float(centre_km[0]), float(centre_km[1]), float(half_width_km))
        if camera == self._camera:
            return
        self._camera = camera
        self.scale_px_per_km = self.size / (2.0 * camera[2])
        self.scale_bar_m = self._scale_bar_length_m()
        self._background = self._draw_background()

    def _follow_camera(self, trail: list[np.ndarray], targets: list[np.ndarray]) -> tuple[tuple[float, float], float]:
        """Centre and half width that hold the recent trail and the targets with a margin."""
        points = np.concatenate(
            [np.concatenate(trail[-FOLLOW_TRAIL_STEPS:]), np.concatenate(targets[-FOLLOW_TRAIL_STEPS:])]
        )
        points = points[np.isfinite(points).all(axis=1)]
        if not len(points):
            return self.view_centre_km, self.view_half_width_km
        lo, hi = points.min(axis=0), points.max(axis=0)
        half = max(0.5 * float(np.max(hi - lo)) * (1.0 + FOLLOW_MARGIN), FOLLOW_MIN_HALF_WIDTH_KM)
        half = FOLLOW_MIN_HALF_WIDTH_KM * 2.0 ** (math.ceil(4.0 * math.log2(half / FOLLOW_MIN_HALF_WIDTH_KM) - 1e-9) / 4.0)
        centre = 0.5 * (lo + hi)
        return (float(centre[0]), float(centre[1])), min(half, 1.0e4)

    # --- drawing
    def _scale_bar_length_m(self) -> int:
        """The longest nice length that fits in a fifth of the view."""
        limit_m = 0.2 * 2.0 * self._camera[2] * 1000.0
        fitting = [length for length in _NICE_LENGTHS_M if length <= limit_m]
        return fitting[-1] if fitting else _NICE_LENGTHS_M[0]

    def _draw_background(self) -> pygame.Surface:
        size, k = self.size, self.scale_px_per_km
        bg = pygame.Surface((size, size))
        bg.fill(BACKGROUND)
        # Grid at the scale bar's spacing, axes through the origin.
        spacing_km = self.scale_bar_m / 1000.0
        cx, cy, h = self._camera
        if spacing_km * k >= 8:
            first_x = math.ceil((cx - h) / spacing_km)
            last_x = math.floor((cx + h) / spacing_km)
            for i in range(first_x, last_x + 1):
                x = (i * spacing_km - cx + h) * k
                pygame.draw.line(bg, AXES if i == 0 else GRID, (x, 0), (x, size - 1))
            first_y = math.ceil((cy - h) / spacing_km)
            last_y = math.floor((cy + h) / spacing_km)
            for i in range(first_y, last_y + 1):
                y = (cy + h - i * spacing_km) * k
                pygame.draw.line(bg, AXES if i == 0 else GRID, (0, y), (size - 1, y))
        # The square the trackers start in.
        a = self.config.init_area_km
        corners = self.to_pixels(np.array([[-a, a], [a, -a]]))
        (x0, y0), (x1, y1) = corners
        pygame.draw.rect(bg, INIT_AREA, pygame.Rect(round(x0), round(y0), round(x1 - x0), round(y1 - y0)), 1)
        # Scale bar, bottom left, with its length in metres.
        margin = max(6, size // 40)
        bar_px = self.scale_bar_m / 1000.0 * k
        y = size - margin
        x0, x1 = margin, margin + bar_px
        tick = max(3, size // 100)
        pygame.draw.line(bg, TEXT, (x0, y), (x1, y), self._line_px)
        pygame.draw.line(bg, TEXT, (x0, y - tick), (x0, y + tick // 2), self._line_px)
        pygame.draw.line(bg, TEXT, (x1, y - tick), (x1, y + tick // 2), self._line_px)
        label = self._text(_format_metres(self.scale_bar_m))
        bg.blit(label, (x0 + (bar_px - label.get_width()) / 2, y - tick - 2 - label.get_height()))
        return bg

    def _draw(self, snap: _Snapshot) -> None:
        canvas = self._canvas
        trail = list(self._trail)
        if not trail or not np.array_equal(trail[-1], snap.tracker_pos):
            trail.append(snap.tracker_pos)
        targets = list(self._target_trail)
        if not targets or not np.array_equal(targets[-1], snap.target_pos):
            targets.append(snap.target_pos)
        if self.view == "follow":
            self._set_camera(*self._follow_camera(trail, targets))
        canvas.blit(self._background, (0, 0))
        n, m = snap.tracker_pos.shape[0], snap.target_pos.shape[0]
        tracker_px = self.to_pixels(snap.tracker_pos)
        target_px = self.to_pixels(snap.target_pos)
        estimate_px = self.to_pixels(snap.estimate)

        # Target paths (moving targets only), then tracker trails fading from old to new.
        if len(targets) > 1:
            path = self.to_pixels(np.stack(targets))  # [T, M, 2]
            for j in range(m):
                pts = path[:, j]
                if np.any(pts != pts[0]):
                    pygame.draw.lines(canvas, _blend(BACKGROUND, target_colour(j), 0.45), False, pts.tolist(), 1)
        if len(trail) > 1:
            path = self.to_pixels(np.stack(trail))  # [T, N, 2]
            chunks = min(_FADE_CHUNKS, len(trail) - 1)
            bounds = np.linspace(0, len(trail) - 1, chunks + 1).round().astype(int)
            for i in range(n):
                colour = tracker_colour(i)
                pts = path[:, i]
                for c in range(chunks):
                    lo, hi = bounds[c], bounds[c + 1]
                    if hi > lo:
                        shade = _blend(BACKGROUND, colour, 0.2 + 0.8 * (c + 1) / chunks)
                        pygame.draw.lines(canvas, shade, False, pts[lo : hi + 1].tolist(), self._line_px)

        # Ranges measured this step: a faint circle around each tracker per target.
        if self.show_ranges:
            for i in range(n):
                shade = _blend(BACKGROUND, tracker_colour(i), 0.3)
                for j in range(m):
                    r = snap.ranges[i, j]
                    radius = r * self.scale_px_per_km
                    if r >= 0 and 1.0 <= radius <= 4 * self.size:
                        pygame.draw.circle(canvas, shade, tracker_px[i].tolist(), radius, 1)

        # Estimates: particles, the 95% ellipse, and a cross joined to the true target, once there is one.
        c = self._cross_px
        for j in range(m):
            if not snap.has_estimate[j]:
                continue
            light = _blend(BACKGROUND, target_colour(j), 0.55)
            if snap.samples is not None:
                for x, y in self.to_pixels(snap.samples[j]):
                    if self._inside(x, y):
                        canvas.set_at((int(x), int(y)), light)
            outline = self._ellipse_px(snap.estimate[j], snap.covariance[j])
            if outline is not None:
                pygame.draw.lines(canvas, light, True, outline.tolist(), 1)
            ex, ey = estimate_px[j]
            pygame.draw.line(canvas, _blend(BACKGROUND, target_colour(j), 0.5), (ex, ey), target_px[j].tolist(), 1)
            colour = estimate_colour(j)
            pygame.draw.line(canvas, colour, (ex - c, ey - c), (ex + c, ey + c), self._line_px)
            pygame.draw.line(canvas, colour, (ex - c, ey + c), (ex + c, ey - c), self._line_px)

        # Where each tracker started: a ring in its colour.
        start_px = self.to_pixels(trail[0])
        ring = max(3, int(round(0.6 * self._marker_px)))
        for i in range(n):
            x, y = start_px[i]
            if self._inside(x, y):
                pygame.draw.circle(canvas, tracker_colour(i), (x, y), ring, self._line_px)

        # Trackers: triangles along the heading (y is flipped on screen).
        length = self._marker_px
        for i in range(n):
            x, y = tracker_px[i]
            if self._inside(x, y):
                h = snap.heading[i]
                pts = [
                    (x + length * math.cos(h), y - length * math.sin(h)),
                    (x + 0.6 * length * math.cos(h + 2.5), y - 0.6 * length * math.sin(h + 2.5)),
                    (x + 0.6 * length * math.cos(h - 2.5), y - 0.6 * length * math.sin(h - 2.5)),
                ]
                pygame.draw.polygon(canvas, tracker_colour(i), pts)
                pygame.draw.polygon(canvas, OUTLINE, pts, 1)
            else:
                self._edge_marker(x, y, tracker_colour(i))

        # True targets last, so a tracker passing overhead never hides them.
        r = self._target_radius
        for j in range(m):
            x, y = target_px[j]
            if self._inside(x, y):
                pygame.draw.circle(canvas, target_colour(j), (x, y), r)
                pygame.draw.circle(canvas, OUTLINE, (x, y), r + 1, 1)
            else:
                self._edge_marker(x, y, target_colour(j))

        # Step count and estimation errors, top left; the legend, top right.
        margin = max(4, self.size // 80)
        y = margin
        for text in self.status_lines(snap):
            line = self._text(text)
            canvas.blit(line, (margin, y))
            y += line.get_height() + 2
        self.drawn_legend = self.show_legend and self.size >= LEGEND_MIN_SIZE_PX
        if self.drawn_legend:
            if self._legend is None:
                self._legend = self._draw_legend()
            canvas.blit(self._legend, (self.size - margin - self._legend.get_width(), margin))

    def _draw_legend(self) -> pygame.Surface:
        """Vehicle (triangle), target (disc), estimate (cross), start (ring), on a light panel."""
        labels = [self._text(t) for t in ("vehicle", "target", "estimate", "start")]
        row = max(max(lab.get_height() for lab in labels), int(2 * self._marker_px)) + 2
        icon = int(2 * self._marker_px) + 4
        pad = max(3, self.size // 120)
        width = pad * 3 + icon + max(lab.get_width() for lab in labels)
        height = pad * 2 + row * len(labels)
        panel = pygame.Surface((width, height))
        panel.fill(LEGEND_PANEL)
        pygame.draw.rect(panel, AXES, panel.get_rect(), 1)
        ink, length, c = LEGEND_INK, self._marker_px, self._cross_px
        for k, label in enumerate(labels):
            cx, cy = pad + icon / 2, pad + row * k + row / 2
            if k == 0:  # vehicle: the tracker's triangle, pointing right
                pts = [(cx + length * 0.8, cy), (cx - 0.6 * length, cy - 0.45 * length), (cx - 0.6 * length, cy + 0.45 * length)]
                pygame.draw.polygon(panel, ink, pts)
            elif k == 1:  # target: the disc
                pygame.draw.circle(panel, ink, (cx, cy), self._target_radius)
            elif k == 2:  # estimate: the cross
                pygame.draw.line(panel, ink, (cx - c, cy - c), (cx + c, cy + c), self._line_px)
                pygame.draw.line(panel, ink, (cx - c, cy + c), (cx + c, cy - c), self._line_px)
            else:  # start: the ring
                pygame.draw.circle(panel, ink, (cx, cy), max(3, int(round(0.6 * length))), self._line_px)
            panel.blit(label, (pad * 2 + icon, pad + row * k + (row - label.get_height()) / 2))
        return panel

    def _ellipse_px(self, centre_km: np.ndarray, cov_km2: np.ndarray) -> np.ndarray | None:
        """Pixel outline of the ELLIPSE_SIGMAS contour of ``cov_km2`` around ``centre_km``, or None
        when it is under two pixels across or not a finite covariance."""
        if not np.isfinite(cov_km2).all():
            return None
        values, vectors = np.linalg.eigh(0.5 * (cov_km2 + cov_km2.T))
        axes = ELLIPSE_SIGMAS * np.sqrt(np.maximum(values, 0.0))
        if axes.max() * self.scale_px_per_km < 1.0:
            return None
        angle = np.linspace(0.0, 2.0 * math.pi, _ELLIPSE_POINTS, endpoint=False)
        circle = np.stack((np.cos(angle) * axes[0], np.sin(angle) * axes[1]), axis=1)
        return self.to_pixels(centre_km + circle @ vectors.T)

    def _inside(self, x: float, y: float) -> bool:
        return 0.0 <= x < self.size and 0.0 <= y < self.size

    def _edge_marker(self, x: float, y: float, colour: tuple[int, int, int]) -> None:
        """Something outside the view: a hollow disc where it left the picture."""
        r = self._target_radius
        px = min(max(x, r + 1), self.size - r - 2)
        py = min(max(y, r + 1), self.size - r - 2)
        pygame.draw.circle(self._canvas, colour, (px, py), r, max(1, r // 3))

    def _text(self, text: str) -> pygame.Surface:
        surface = self._text_cache.get(text)
        if surface is None:
            if len(self._text_cache) > 512:
                self._text_cache.clear()
            if self._font is not None:
                surface = self._font.render(text, True, TEXT)
            else:
                surface = _bitmap_text(text, TEXT, self._glyph_px)
            self._text_cache[text] = surface
        return surface

    def _show(self) -> None:
        if self._window is None:
            pygame.display.init()
            self._window = pygame.display.set_mode((self.size, self.size))
            pygame.display.set_caption(f"rostrack tracking_v0 ({self.config.num_trackers} x {self.config.num_targets})")
            self._clock = pygame.time.Clock()
        self._window.blit(self._canvas, (0, 0))
        pygame.event.pump()
        pygame.display.flip()
        if self.human_fps and pygame.display.get_driver() != "dummy":
            self._clock.tick(self.human_fps)


def _format_metres(metres: float) -> str:
    return f"{metres:.0f} m"


def format_error_m(metres: float) -> str:
    """An estimation error to 0.1 m: 0.17 -> "0.2 m", 1234.56 -> "1234.6 m"."""
    return f"{metres:.1f} m" if math.isfinite(metres) else "- m"


def _load_font(size: int) -> Any:
    """pygame's default font (initialises only ``pygame.font``), or None if fonts are unavailable."""
    try:
        if not pygame.font.get_init():
            pygame.font.init()
        return pygame.font.Font(None, size)
    except Exception:  # no SDL_ttf, no bundled font file: fall back to the bitmap glyphs
        return None


# A 3 x 5 bitmap font for the fallback labels (rows top to bottom, "1" = ink).
_GLYPHS = {
    "0": "111101101101111", "1": "010110010010111", "2": "111001111100111", "3": "111001111001111",
    "4": "101101111001001", "5": "111100111001111", "6": "111100111101111", "7": "111001001001001",
    "8": "111101111101111", "9": "111101111001111", " ": "000000000000000", "-": "000000111000000",
    ".": "000000000000010", ",": "000000000010100", "/": "001001010100100", "(": "010100100100010",
    ")": "010001001001010", "m": "000000111111101", "k": "100101110101101", "s": "000011010001110",
    "t": "010111010010011", "e": "000111111100011", "p": "000111101111100", "r": "000110101100100",
    "o": "000111101101111", "a": "000011101101011", "c": "000011100100011", "g": "011101011001110",
    "h": "100100111101101", "i": "010000010010010", "l": "010010010010011", "n": "000000110101101",
    "v": "000000101101010", "d": "001001011101011",
}


def _bitmap_text(text: str, colour: tuple[int, int, int], px: int) -> pygame.Surface:
    """``text`` in the 3 x 5 glyphs, ``px`` pixels per dot, on a transparent surface."""
    advance = 4 * px
    surface = pygame.Surface((max(1, advance * len(text)), 5 * px), pygame.SRCALPHA)
    for n, char in enumerate(text):
        bits = _GLYPHS.get(char.lower(), _GLYPHS[" "])
        for b, bit in enumerate(bits):
            if bit == "1":
                row, col = divmod(b, 3)
                surface.fill(colour, pygame.Rect(n * advance + col * px, row * px, px, px))
    return surface
