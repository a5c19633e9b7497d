"""The one painter of the rig's scene (viz/scene.py), read back from a surface's pixels.

The bob is drawn where theta says (MODEL.md: 0 hanging, pi upright, counter-clockwise seen
from the front, so a positive theta swings the bob towards +x), for several angles and cart
positions; the ghost in its own colour where its (x, theta) puts it; the end stops at
+/- half_length (or stop_x).  The expected pixels are computed here from the scale and
origin, independently of Scene's own map.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
pygame = pytest.importorskip("pygame")

from pendulum_twin.viz.scene import Scene, Style  # noqa: E402

BG = (255, 255, 255)
BOB = (200, 0, 0)
PIVOT = (0, 200, 0)
GHOST = (250, 150, 0)
GHOST_ROD = (250, 200, 150)
STOP = (0, 0, 200)
STYLE = Style(background=BG, rail=(90, 90, 90), rail_width=2, stop=STOP, stop_size=10, cart=(60, 60, 160),
              cart_size=(30, 16), rod=(0, 0, 0), rod_width=3, tip=BOB, tip_radius=6, pivot=PIVOT, pivot_radius=4)

HALF, L = 0.3, 0.2          # the rod drawn 2 l = 0.4 m from the pivot
SCALE, CX, CY = 500.0, 400.0, 260.0
RECT = (0, 0, 800, 500)


def _scene(**kw) -> Scene:
    return Scene(HALF, L, RECT, scale=SCALE, origin=(CX, CY), **kw)


def replace_style(**kw) -> Style:
    return replace(STYLE, **kw)


def _surface():
    return pygame.Surface(RECT[2:])


def _centroid(surface, colour) -> np.ndarray:
    img = pygame.surfarray.array3d(surface)  # (w, h, 3)
    xs, ys = np.nonzero(np.all(img == np.array(colour), axis=-1))
    assert len(xs) > 5, f"colour {colour} not drawn"
    return np.array([xs.mean(), ys.mean()])


def _expected_bob(x: float, theta: float, r: float = 2 * L) -> np.ndarray:
    # screen y grows downwards: the bob hangs below the pivot at theta = 0
    return np.array([CX + SCALE * (x + r * math.sin(theta)), CY + SCALE * r * math.cos(theta)])


@pytest.mark.parametrize("x,theta", [(0.0, 0.0), (0.0, math.pi), (0.1, 0.5), (-0.2, 2.4), (0.25, -1.2),
                                     (-0.05, math.pi / 2)])
def test_the_bob_is_drawn_where_theta_says(x, theta):
    surf = _surface()
    _scene().draw(surf, x, theta, STYLE)
    np.testing.assert_allclose(_centroid(surf, BOB), _expected_bob(x, theta), atol=1.0)
    np.testing.assert_allclose(_centroid(surf, PIVOT), [CX + SCALE * x, CY], atol=1.0)
    assert surf.get_at((0, 0))[:3] == BG


def test_positive_theta_swings_the_bob_to_plus_x_and_pi_is_upright():
    scene = _scene()
    surf = _surface()
    scene.draw(surf, 0.0, 0.3, STYLE)
    bob = _centroid(surf, BOB)
    assert bob[0] > CX + 20 and bob[1] > CY + 100     # right of and below the pivot
    surf = _surface()
    scene.draw(surf, 0.0, math.pi, STYLE)
    bob = _centroid(surf, BOB)
    assert abs(bob[0] - CX) < 1 and bob[1] < CY - 150  # straight above
    assert scene.tip_px(0.0, 0.3) == tuple(np.round(_expected_bob(0.0, 0.3)).astype(int))


def test_the_rod_runs_between_its_near_and_far_ends():
    surf = _surface()
    # a rod sticking 0.1 m out beyond the pivot, 0.3 m to the tip; hanging straight down
    _scene(rod=(-0.1, 0.3)).draw(surf, 0.1, 0.0, replace_style(pivot=None, cart=None))
    col = pygame.surfarray.array3d(surf)[int(CX + SCALE * 0.1)]
    ys = np.flatnonzero(np.all(col == 0, axis=-1))
    assert ys.min() == pytest.approx(CY - SCALE * 0.1, abs=2)
    np.testing.assert_allclose(_centroid(surf, BOB), _expected_bob(0.1, 0.0, r=0.3), atol=1.0)


@pytest.mark.parametrize("gx,gth", [(-0.15, 1.0), (0.2, -2.0)])
def test_the_ghost_is_drawn_in_its_colour_where_its_state_says(gx, gth):
    surf = _surface()
    ghost = STYLE.as_ghost(cart=GHOST, rod=GHOST_ROD)
    _scene().draw(surf, 0.05, 0.2, STYLE, ghost=(gx, gth), ghost_style=ghost)
    # the ghost's cart: an outline centred on its pivot (its rod covers a bit of it: the
    # middle of its extent); its rod towards its tip; no markers
    img = pygame.surfarray.array3d(surf)
    xs, ys = np.nonzero(np.all(img == np.array(GHOST), axis=-1))
    assert len(xs) > 20
    np.testing.assert_allclose([(xs.min() + xs.max()) / 2, (ys.min() + ys.max()) / 2], [CX + SCALE * gx, CY],
                               atol=1.0)
    assert xs.max() - xs.min() + 1 == STYLE.cart_size[0]
    rod = _centroid(surf, GHOST_ROD)
    mid = (np.array([CX + SCALE * gx, CY]) + _expected_bob(gx, gth)) / 2
    assert np.hypot(*(rod - mid)) < 12
    # the rig on top keeps its markers: one bob, one pivot, at the rig's state
    np.testing.assert_allclose(_centroid(surf, BOB), _expected_bob(0.05, 0.2), atol=1.0)
    np.testing.assert_allclose(_centroid(surf, PIVOT), [CX + SCALE * 0.05, CY], atol=1.0)


def test_the_ghost_outline_grows_and_the_default_ghost_colours():
    from pendulum_twin.viz import scene as S
    surf = _surface()
    _scene().draw(surf, 0.0, 0.0, STYLE, ghost=(-0.1, 0.0), ghost_style=STYLE.as_ghost(grow=8))
    img = pygame.surfarray.array3d(surf)
    xs, ys = np.nonzero(np.all(img == np.array(S.GHOST), axis=-1))
    assert xs.max() - xs.min() + 1 == STYLE.cart_size[0] + 8
    assert ys.max() - ys.min() + 1 == STYLE.cart_size[1] + 8
    assert np.any(np.all(img == np.array(S.GHOST_ROD), axis=-1))


def _stops(surface) -> list[float]:
    img = pygame.surfarray.array3d(surface)
    xs = np.flatnonzero(np.any(np.all(img == np.array(STOP), axis=-1), axis=1))
    assert len(xs) > 2
    return [xs[xs < xs.mean()].mean(), xs[xs > xs.mean()].mean()]


@pytest.mark.parametrize("shape,width", [("post", 6), ("dot", 2 * 10)])
def test_the_end_stops_are_at_plus_minus_half_length(shape, width):
    surf = _surface()
    _scene().draw_track(surf, replace_style(stop_shape=shape))
    np.testing.assert_allclose(_stops(surf), [CX - SCALE * HALF, CX + SCALE * HALF], atol=1.0)
    # a post: 6 px wide, 2 stop_size high; a dot: as wide as it is high (radius stop_size)
    img = pygame.surfarray.array3d(surf)
    xs, ys = np.nonzero(np.all(img == np.array(STOP), axis=-1))
    right = xs > CX
    assert xs[right].max() - xs[right].min() + 1 == pytest.approx(width, abs=1)
    assert ys[right].max() - ys[right].min() + 1 == pytest.approx(2 * 10, abs=1)
    # and elsewhere if asked (the play window: half the cart beyond the travel)
    surf = _surface()
    _scene(stop_x=HALF + 0.05).draw_track(surf, replace_style(stop_shape=shape))
    np.testing.assert_allclose(_stops(surf), [CX - SCALE * (HALF + 0.05), CX + SCALE * (HALF + 0.05)], atol=1.0)


@pytest.mark.parametrize("rect,tight", [((40, 20, 600, 400), "height"), ((40, 20, 300, 800), "width")])
def test_the_fit_keeps_track_and_swing_inside_the_rectangle(rect, tight):
    # no scale given: the track +/- (stop_x + 0.03 m) and the swing +/- (2 l + 0.02 m) fit
    # into the rectangle less 10 px on every side and 30 px at the top
    scene = Scene(HALF, L, rect, margin_px=10, top_px=30)
    x0, y0, w, h = rect
    assert scene.cx == x0 + w / 2 and scene.cy == y0 + 30 + (h - 30) / 2
    left, right = scene.point(-HALF - 0.03, 0.0), scene.point(HALF + 0.03, 0.0)
    up, down = scene.point(0.0, 2 * L + 0.02), scene.point(0.0, -2 * L - 0.02)
    assert left[0] >= x0 + 10 - 1 and right[0] <= x0 + w - 10 + 1
    assert up[1] >= y0 + 30 + 10 - 1 and down[1] <= y0 + h - 10 + 1
    # the tight direction touches its margins
    if tight == "width":
        assert left[0] - (x0 + 10) <= 1 and (x0 + w - 10) - right[0] <= 1
    else:
        assert up[1] - (y0 + 40) <= 1 and (y0 + h - 10) - down[1] <= 1


def test_the_style_checks_its_stop_shape():
    with pytest.raises(ValueError, match="stop_shape"):
        Style(stop_shape="square")


def test_importing_the_scene_does_not_import_pygame():
    code = ("import sys; from pendulum_twin.viz.scene import Scene, Style; "
            "s = Scene(0.3, 0.2, (0, 0, 100, 100)); s.point(0.1, 0.0); Style.to_scale(s); "
            "print('pygame' in sys.modules)")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.strip() == "False"
