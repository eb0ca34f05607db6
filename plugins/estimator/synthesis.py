"""Render and compare (beyond the paper): the touch the drawing predicts at an estimate,
estimated again, shows the pipeline's own displacement there, which is taken off.

The reconstruction and the registration err by a smooth function of where the opening lies
in the view: the gradient model misreads walls facing some directions (a ring's centre comes
out 0.05-0.1 mm off, always the same way), and an opening cut by the view pulls the peg
toward what is left of it. Render the recipe's peg and hole, placed as the estimate says,
with the sensor's forward model (Taxim's GelSight Mini), estimate that synthetic touch the
same way, and the difference between the two answers is the pipeline's displacement at that
placement; near the truth it is the displacement the real estimate suffered
(:func:`displacement_taken_off`).

It is worth what the forward model's match to the sensor is worth. So it applies only where
the model reproduces the sensor's own no-contact frame (:meth:`ForwardModel.mismatch`), at
the model's frame size and scale; on a sensor the model does not describe it stays off.
Poses are sensor-frame ``SE2`` (mm, degrees); frames are ``TactileFrame``.
"""

from __future__ import annotations

import threading

import cv2
import numpy as np

from cell.contracts import TactileFrame
from cell.geometry import SE2, wrap_deg
from cell.recipe import ConnectorRecipe
from plugins.estimator.photometric import match_illumination

#: the most (grey levels, mean absolute over pixels and channels) by which the sensor's
#: no-contact frame, brought to the model's brightness and both blurred by
#: ``MISMATCH_BLUR_PX`` (the pixel noise averaged out), may differ from the forward model's
#: for the correction to apply: the simulated Mini reads 0.29 at its own noise and 0.30 at
#: 4 grey levels and 10 % drift; ``bench.other_sensor``'s Mini (another gel's vignetting,
#: LED gains and offset) reads 3.55
BACKGROUND_MISMATCH_MAX = 1.5
MISMATCH_BLUR_PX = 3.0
#: the largest displacement (mm at the peg's centre, deg) taken off: beyond it the synthetic
#: touch did not come back near the estimate (an opening turned 180°, a cut landing that
#: slid), so the displacement there says nothing about the estimate's own
MAX_SHIFT_MM = 0.5
MAX_TURN_DEG = 5.0


def _blurred(image: np.ndarray) -> np.ndarray:
    return cv2.GaussianBlur(image.astype(np.float32), (0, 0), MISMATCH_BLUR_PX)


def displacement(estimate: SE2, re_estimate: SE2, anchor: np.ndarray) -> tuple[float, float]:
    """How far (mm) ``re_estimate`` lands the point ``anchor`` (peg-touch frame, (2,)) from
    where ``estimate`` lands it, and by how much (deg) it turns from it."""
    a = estimate.apply(anchor[None])[0]
    b = re_estimate.apply(anchor[None])[0]
    turn = wrap_deg(re_estimate.theta_deg - estimate.theta_deg)
    return float(np.hypot(*(b - a))), abs(turn)


def displacement_taken_off(estimate: SE2, re_estimate: SE2) -> SE2:
    """The estimate with the pipeline's displacement undone, to first order.

    ``re_estimate`` is the pipeline's answer on the touch rendered at ``estimate``: the
    pipeline moved that touch by ``D = estimate⁻¹ · re_estimate`` (in the peg's frame; the
    same composition follows from a displacement in the sensor's frame), and the real touch,
    close by, by about as much, so the truth is about ``estimate · D⁻¹``."""
    moved = estimate.inverse() @ re_estimate
    return estimate @ moved.inverse()


#: how much nearer the observed turn the correction's rendered answer must come than the
#: estimate's own (a fraction of the latter's distance) for the correction's turn to win: at
#: a tie the displacement has vanished at the correction (a jump), which explains nothing
#: (development poses, M12, random 77 and 79, edge-lattice 78: at 1.0 ties let turns 1-4°
#: worse than the kept turn through; at 0.5 one is, 0.31 -> 1.46°)
EXPLAINED_FRACTION = 0.5


def turn_explained(estimate: SE2, back: SE2, again: SE2) -> bool:
    """Whether the corrected turn explains the observed ``estimate`` clearly better than the
    estimate's own turn does: two hypotheses of the truth, each rendered and estimated, and
    the correction wins if its answer comes within ``EXPLAINED_FRACTION`` of the distance by
    which the estimate's own misses the observation (pick by measurement). ``back`` is the
    pipeline's answer on the touch rendered at ``estimate``, ``again`` its answer on the
    touch rendered at the correction (:func:`displacement_taken_off`); turns in degrees."""
    observed = estimate.theta_deg
    near = abs(wrap_deg(again.theta_deg - observed))
    return near < EXPLAINED_FRACTION * abs(wrap_deg(back.theta_deg - observed))


class ForwardModel:
    """The simulated GelSight Mini (Taxim) rendering the recipe's touches, for frames of its
    size and scale. The renderer is imported on first use (JAX compiles for a few seconds);
    the peg's touch and the no-contact frame are rendered once."""

    def __init__(self, recipe: ConnectorRecipe):
        self.recipe = recipe
        self._lock = threading.Lock()
        self._peg: TactileFrame | None = None
        self._background: np.ndarray | None = None
        self._mismatch: dict[int, float] = {}

    @staticmethod
    def describes(frame: TactileFrame) -> bool:
        """Whether the model renders frames of this one's size and scale."""
        from plugins.sensor.taxim_sensor import HEIGHT_PX, MM_PER_PIXEL, WIDTH_PX

        return frame.image.shape[:2] == (HEIGHT_PX, WIDTH_PX) and (
            abs(frame.mm_per_pixel - MM_PER_PIXEL) <= 1e-3 * MM_PER_PIXEL
        )

    def mismatch(self, background: TactileFrame) -> float:
        """How unlike the model's no-contact frame the sensor's is (grey levels): the mean
        absolute difference once the sensor's frame is brought to the model's brightness
        and both are blurred; infinite for a frame the model does not describe. Cached for
        the latest frame."""
        if not self.describes(background):
            return float("inf")
        key = hash(background.image.tobytes())
        with self._lock:
            if key not in self._mismatch:
                if self._background is None:
                    from plugins.sensor.taxim_sensor import no_contact_image

                    self._background = no_contact_image()
                model = self._background
                seen = match_illumination(background.image, model)
                diff = _blurred(seen) - _blurred(model)
                self._mismatch = {key: float(np.abs(diff).mean())}
            return self._mismatch[key]

    def _render(self, kind: str, T_s_part: SE2, like: TactileFrame) -> TactileFrame:
        from plugins.sensor.taxim_sensor import render_part

        shape, px = like.image.shape[:2], like.mm_per_pixel
        image, _, _ = render_part(self.recipe, kind, T_s_part, shape, px)
        return TactileFrame(image, px, like.stamp_s, kind)

    def peg_frame(self, like: TactileFrame) -> TactileFrame:
        """The peg's touch as the drawing predicts it: the tip centred, unturned."""
        with self._lock:
            if self._peg is None:
                self._peg = self._render("peg", SE2(), like)
            return self._peg

    def hole_frame(self, T_s_hole: SE2, like: TactileFrame) -> TactileFrame:
        """The hole's touch as the drawing predicts it with the opening at ``T_s_hole``."""
        return self._render("hole", T_s_hole, like)
