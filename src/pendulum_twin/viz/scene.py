"""The rig's scene, painted in one place: track, end stops, cart, rod and bob, a ghost.

Every window that shows the rig draws it through this module: the Gymnasium
environments' ``render()`` (:mod:`pendulum_twin.envs.render`), the Lab-1
``DigitalTwin.render()``, the ``play`` window (:mod:`.viewer`) and ``live``'s window
(:mod:`.shadow_window`).  They differ only in the rectangle, the scale and the
:class:`Style` (colours and pixel sizes); the geometry and the world-to-pixel map are
the :class:`Scene`'s.

Conventions (MODEL.md section 1, :mod:`pendulum_twin.physics.conventions`): the rig's
plane seen from the front, x [m] along the track positive to the right, y [m] up with
the pivot at y = 0; theta [rad] 0 hanging down, pi upright, increasing counter-clockwise,
so the point at distance r along the rod is ``(x + r sin theta, -r cos theta)`` (a small
positive theta swings the bob towards +x).  Screen y grows downwards.

Usage::

    scene = Scene(half_length=0.25, length=0.184, rect=(0, 0, 600, 300))
    scene.draw(surface, x, theta, style, ghost=(x_rec, theta_rec))

pygame (the ``viewer`` extra) is imported by the drawing methods only: building a
:class:`Scene` or a :class:`Style` needs numpy alone, so the packages that paint can
import this module without importing pygame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..errors import require

Colour = tuple[int, int, int]

# ---- the play and live windows' look (sizes of drawn parts; none enters the physics) ----
CART_WIDTH = 0.10    # [m] drawn cart body; the end stops are drawn where it touches them
CART_HEIGHT = 0.05   # [m]
ROD_WIDTH = 0.012    # [m]
STOP_HEIGHT = 0.05   # [m] half the height of an end stop's post
COM_RADIUS = 0.012   # [m] the centre-of-mass marker

RAIL = (120, 120, 125)
STOP = (60, 60, 65)
CART = (70, 110, 160)
ROD = (30, 50, 90)
COM = (250, 200, 40)
TIP = (220, 30, 30)       # unique in the scene: the tests find the tip by this colour
PIVOT = (20, 170, 90)     # unique in the scene: the tests find the pivot by this colour
GHOST = (240, 140, 30)
GHOST_ROD = (245, 190, 130)

STOP_SHAPES = ("post", "dot")


def _pygame():
    return require("pygame", "viewer")


def rod_point(x: float, theta: float, r: float) -> tuple[float, float]:
    """World position [m] of the point ``r`` [m] along the rod from the pivot of a cart at
    ``x`` with the rod at ``theta``: ``(x + r sin theta, -r cos theta)``."""
    return x + r * math.sin(theta), -r * math.cos(theta)


def rod_extent(params) -> tuple[float, float]:
    """Distances [m] from the pivot to the two ends of the drawn rod, for a
    :class:`~pendulum_twin.physics.params.Params`.

    The rod is drawn as the uniform rod with the parameters' mass and inertia about its
    centre of mass (half-length sqrt(3 I / m)) centred on the centre of mass at l; for
    the Lab-1 rod (0.7 m, l = 0.35 m) it runs from the pivot (0) to the tip (0.7 m).
    """
    l = params.pendulum.length
    m = params.pendulum.mass
    half = math.sqrt(3 * params.pendulum.inertia / m) if m > 0 else l
    return l - half, l + half


@dataclass(frozen=True)
class Style:
    """Colours and pixel sizes of a painted rig.  A colour of None: that part is not drawn.

    Attributes
    ----------
    background : fill of the scene's rectangle before the track (None: left as it is).
    rail, rail_width : the track's line between the end stops.
    stop, stop_shape, stop_size : the end stops: ``"post"`` (a 6 px wide bar,
        ``stop_size`` its half height) or ``"dot"`` (a disc of radius ``stop_size``).
    cart, cart_size, cart_outline, cart_radius : the cart's body, (width, height) [px]
        centred on the pivot; ``cart_outline`` its line width (0: filled); corner radius.
    rod, rod_width : the rod, from ``Scene.rod_near`` to ``Scene.rod_far``.
    com, com_radius : the centre-of-mass marker at ``Scene.pendulum_length`` (l) along the rod.
    tip, tip_radius : the bob / tip marker at the rod's far end.
    pivot, pivot_radius : the pivot marker on the cart.
    """

    background: Colour | None = None
    rail: Colour | None = RAIL
    rail_width: int = 4
    stop: Colour | None = STOP
    stop_shape: str = "post"
    stop_size: int = 8
    cart: Colour | None = CART
    cart_size: tuple[int, int] = (48, 24)
    cart_outline: int = 0
    cart_radius: int = 3
    rod: Colour | None = ROD
    rod_width: int = 5
    com: Colour | None = None
    com_radius: int = 3
    tip: Colour | None = None
    tip_radius: int = 5
    pivot: Colour | None = None
    pivot_radius: int = 5

    def __post_init__(self) -> None:
        if self.stop_shape not in STOP_SHAPES:
            raise ValueError(f"Style.stop_shape '{self.stop_shape}' is not one of {', '.join(STOP_SHAPES)}")

    def as_ghost(self, cart: Colour = GHOST, rod: Colour = GHOST_ROD, grow: int = 0) -> Style:
        """This style as a ghost (a recording, the measured rig): the cart an outline in
        ``cart`` grown by ``grow`` px each way (so it stays visible around a rig that sits
        exactly on it), the rod in ``rod``, no markers."""
        w, h = self.cart_size
        return replace(self, background=None, cart=cart, rod=rod, cart_outline=2,
                       cart_size=(w + grow, h + grow), com=None, tip=None, pivot=None)

    @classmethod
    def to_scale(cls, scene: Scene, cart: Colour = CART, rod: Colour = ROD) -> Style:
        """The ``play`` and ``live`` windows' look: the cart (CART_WIDTH x CART_HEIGHT),
        the rod (ROD_WIDTH) and the end stops drawn to ``scene``'s scale; centre of mass,
        tip (TIP) and pivot (PIVOT) marked."""
        return cls(rail=RAIL, rail_width=4, stop=STOP, stop_shape="post", stop_size=scene.length(STOP_HEIGHT, 8),
                   cart=cart, cart_size=(scene.length(CART_WIDTH, 6), scene.length(CART_HEIGHT, 4)),
                   cart_outline=0, cart_radius=3, rod=rod, rod_width=scene.length(ROD_WIDTH, 3),
                   com=COM, com_radius=max(3, scene.length(COM_RADIUS)), tip=TIP, tip_radius=5,
                   pivot=PIVOT, pivot_radius=5)


class Scene:
    """The rig's plane mapped onto a screen rectangle, and the painter of the rig in it.

    Parameters
    ----------
    half_length : the track's half-length x_max [m] (the cart's travel is +/- x_max).
    length : pivot to the pendulum's centre of mass, l [m].
    rect : the target rectangle (x, y, w, h) [px].
    rod : (near, far): distances [m] from the pivot to the drawn rod's ends (default
        (0, 2 l): the Lab-1 rod pivoted at its end; :func:`rod_extent` for a Params).
    stop_x : where the end stops are drawn [m] (default x_max); the rail runs between them.
    scale : pixels per metre; None fits the track (+/- (stop_x + pad[0])) and the full
        swing (+/- (max(rod far, CART_HEIGHT) + pad[1])) into ``rect`` less ``margin_px``
        on every side and ``top_px`` at its top.
    origin : the pixel of the world's origin (x = 0 on the track, the pivot's height);
        default the centre of ``rect`` below its ``top_px``.

    A point (x, y) [m] is drawn at ``(cx + scale x, cy - scale y)``.
    """

    def __init__(self, half_length: float, length: float, rect: tuple[int, int, int, int], *,
                 rod: tuple[float, float] | None = None, stop_x: float | None = None,
                 scale: float | None = None, origin: tuple[float, float] | None = None,
                 margin_px: int = 28, top_px: int = 0, pad: tuple[float, float] = (0.03, 0.02)) -> None:
        self.half_length = float(half_length)
        self.pendulum_length = float(length)
        self.rect = tuple(rect)
        x0, y0, w, h = self.rect
        self.rod_near, self.rod_far = (0.0, 2.0 * self.pendulum_length) if rod is None else map(float, rod)
        self.stop_x = self.half_length if stop_x is None else float(stop_x)
        if scale is None:
            half_w = self.stop_x + pad[0]
            half_h = max(self.rod_far, CART_HEIGHT) + pad[1]
            scale = min((w - 2 * margin_px) / (2 * half_w), (h - top_px - 2 * margin_px) / (2 * half_h))
        self.scale = float(scale)
        if origin is None:
            origin = (x0 + w / 2, y0 + top_px + (h - top_px) / 2)
        self.cx, self.cy = map(float, origin)

    # -- the world-to-pixel map ---------------------------------------------------------
    def __call__(self, xw, yw):
        """(x [m], y [m]) -> (px, py) floats (arrays allowed)."""
        return self.cx + self.scale * np.asarray(xw), self.cy - self.scale * np.asarray(yw)

    def point(self, xw: float, yw: float) -> tuple[int, int]:
        """(x [m], y [m]) -> the nearest pixel (px, py)."""
        px, py = self(xw, yw)
        return int(round(float(px))), int(round(float(py)))

    def length(self, metres: float, minimum: int = 1) -> int:
        """A length [m] in whole pixels, at least ``minimum``."""
        return max(minimum, int(round(self.scale * metres)))

    def pivot_px(self, x: float) -> tuple[int, int]:
        """The pivot's pixel for the cart at x [m]."""
        return self.point(x, 0.0)

    def rod_px(self, x: float, theta: float, r: float) -> tuple[int, int]:
        """The pixel of the point r [m] along the rod (:func:`rod_point`)."""
        return self.point(*rod_point(x, theta, r))

    def tip_px(self, x: float, theta: float) -> tuple[int, int]:
        """The pixel of the rod's far end (the bob, the tip)."""
        return self.rod_px(x, theta, self.rod_far)

    # -- painting -----------------------------------------------------------------------
    def draw_track(self, surface, style: Style) -> None:
        """The rail between the end stops and the stops at +/- stop_x (and the background)."""
        pg = _pygame()
        if style.background is not None:
            surface.fill(style.background, self.rect)
        left, right = self.point(-self.stop_x, 0.0), self.point(self.stop_x, 0.0)
        if style.rail is not None:
            pg.draw.line(surface, style.rail, left, right, style.rail_width)
        if style.stop is not None:
            for px, py in (left, right):
                if style.stop_shape == "dot":
                    pg.draw.circle(surface, style.stop, (px, py), style.stop_size)
                else:
                    pg.draw.rect(surface, style.stop, (px - 3, py - style.stop_size, 6, 2 * style.stop_size))

    def draw_rig(self, surface, x: float, theta: float, style: Style) -> None:
        """The cart at x [m] and the rod at theta [rad], with the style's markers."""
        pg = _pygame()
        pivot = self.pivot_px(x)
        if style.cart is not None:
            body = pg.Rect(0, 0, *style.cart_size)
            body.center = pivot
            pg.draw.rect(surface, style.cart, body, style.cart_outline, border_radius=style.cart_radius)
        tip = self.tip_px(x, theta)
        if style.rod is not None:
            pg.draw.line(surface, style.rod, self.rod_px(x, theta, self.rod_near), tip, style.rod_width)
        if style.com is not None:
            pg.draw.circle(surface, style.com, self.rod_px(x, theta, self.pendulum_length), style.com_radius)
        if style.tip is not None:
            pg.draw.circle(surface, style.tip, tip, style.tip_radius)
        if style.pivot is not None:
            pg.draw.circle(surface, style.pivot, pivot, style.pivot_radius)

    def draw(self, surface, x: float, theta: float, style: Style, ghost: tuple[float, float] | None = None,
             ghost_style: Style | None = None, track: bool = True) -> None:
        """The whole scene: background and track (unless ``track=False``, e.g. drawn once
        into a static background), the ghost at ``ghost = (x, theta)`` if given (in
        ``ghost_style``, default ``style.as_ghost()``) and the rig on top."""
        if track:
            self.draw_track(surface, style)
        if ghost is not None:
            self.draw_rig(surface, float(ghost[0]), float(ghost[1]),
                          style.as_ghost() if ghost_style is None else ghost_style)
        self.draw_rig(surface, float(x), float(theta), style)
