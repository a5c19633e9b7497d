"""What the play and live windows share: their palette and :class:`WorldToScreen`.

The rig's own colours and sizes (cart, rod, track, the ghost) are :mod:`.scene`'s; these
are the windows' panels, text and chart lines.  Nothing here imports pygame.
"""

from __future__ import annotations

from ..physics.params import Params
from .scene import CART_WIDTH, Scene, rod_extent, rod_point

BG = (244, 244, 240)
PANEL = (255, 255, 255)
BORDER = (190, 190, 185)
TEXT = (25, 25, 30)
MUTED = (110, 110, 120)
THETA_LINE = (40, 90, 200)
X_LINE = (20, 140, 80)
HIGHLIGHT = (255, 214, 90)
DRIVING = (255, 150, 60)
REC = (200, 0, 0)


class WorldToScreen(Scene):
    """Metres in the rig's plane (x right, y up, pivot height y = 0) -> pixels: the
    :class:`~.scene.Scene` of the play and live windows.

    The scale fits the track (both end stops, at +/- (x_max + half the drawn cart)) and
    the pendulum's full swing (up and down) into the scene rectangle, from the
    parameters alone.
    """

    def __init__(self, params: Params, rect: tuple[int, int, int, int], margin_px: int = 28) -> None:
        super().__init__(params.track.half_length, params.pendulum.length, rect, rod=rod_extent(params),
                         stop_x=params.track.half_length + CART_WIDTH / 2, margin_px=margin_px, top_px=36)
        self.params = params


def pendulum_tip(params: Params, x: float, theta: float) -> tuple[float, float]:
    """World position [m] of the drawn rod's far end (the tip) for cart x, angle theta."""
    return rod_point(x, theta, rod_extent(params)[1])
