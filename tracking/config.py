"""Tracker parameters (no heavy imports: the CLI reads the defaults for its ``--help``).

The defaults are the robust tracker (README, "Tracking"): iterations until the loss stops improving,
a constant-velocity start chosen by the loss, a hyperparameter regime judged on the fit, the segmentation's
edge bias estimated and taken out. :data:`PAPER` is the paper's tracker (5 iterations from the previous pose,
the regime from mask-to-mask cues, no bias compensation); each robust part can be switched off alone
(``bench/track.py --part ablation``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

from tracking.errors import TrackConfigError

Mode = Literal["adaptive", "fixed", "fixed-aggressive"]
MODES = ("adaptive", "fixed", "fixed-aggressive")
#: how a frame's start pose is chosen: the previous pose (the paper), or also a constant-velocity guess
PREDICTIONS = ("none", "constant-velocity")
#: what the adaptive regime is judged on: the fit of the start pose (robust), or consecutive masks (the paper)
REGIME_CUES = ("fit", "masks")
QUALITIES = ("converged", "lagging", "lost")

#: the plate of rtd synth's tag (9 cm square, 4 mm thick), the default of ``rtd track --tag-plate``
DEFAULT_PLATE_SIZE_M = 0.09
DEFAULT_PLATE_THICKNESS_M = 0.004


def _bad(name: str, problem: str) -> TrackConfigError:
    return TrackConfigError(f"`{name}` {problem}", param=name)


@dataclass(frozen=True)
class TrackerConfig:
    """Tracker parameters (recorded in a run's meta.json).

    ``iters``: AdamW steps per frame on the Tversky loss, or ``"auto"``: until the best loss has not improved
    by a relative ``tol`` for ``patience`` steps (at least ``min_iters``, at most ``max_iters``; a step that
    raises the loss multiplies the learning rate by ``overshoot_decay`` for the rest of the frame); 0 is
    allowed after a contour alignment. ``budget_ms``: a frame's optimisation stops at this time (the contour
    steps and the AdamW steps). ``mode``: ``adaptive`` (regimes) or a fixed learning rate; ``regime_cue``:
    what the adaptive regime looks at (:data:`REGIME_CUES`). ``alpha`` / ``beta``: Tversky weights of false
    positives (rendered, not segmented) and false negatives (segmented, not rendered); ``predict``: one of
    :data:`PREDICTIONS`. ``edge_bias_px``: the segmentation's edge bias to take out at the start (> 0:
    dilated masks; :mod:`tracking.edge_bias`), ``adapt_edge_bias``: estimate it from the fit as the sequence
    goes. ``lost_iou`` / ``lag_iou_drop``: the per-frame quality thresholds (:mod:`tracking.quality`).
    ``contour_iters``: the most Levenberg–Marquardt steps of the contour alignment (:mod:`tracking._contour`)
    before the AdamW steps (0: none, as in the paper), searching the segmentation's edge up to ``search_px``
    pixels from the render's at 960 px image width, in proportion at other widths. ``thin_radius_px``: thin
    false positives (narrower than ``2 r + 1`` px) farther than ``thin_keep_px`` from the previous render are
    opened out of the masks (:mod:`tracking.thin_structures`; 0: off). ``image_shift``: when the start's fit
    shows motion, also try the start that lays its silhouette onto the masks by their image shift
    (:mod:`tracking.image_shift`; with the contour alignment only). ``start_sigma_m`` / ``start_sigma_deg``: while
    the masks do not show the robot moved from the start pose, a prior with these σ (the robot's centre, m; the
    rotation, degrees) holds the contour alignment to it (:mod:`tracking.start_hold`; ``None``: every frame is
    fitted to its masks alone); ``start_gate``: the masks' squared distance from the start (in their own
    information) beyond which the robot moved and the prior is dropped for the rest of the run.
    """

    iters: int | Literal["auto"] = 1
    mode: Mode = "adaptive"
    alpha: float = 0.5
    beta: float = 0.5
    eps: float = 1e-6
    predict: str = "constant-velocity"
    regime_cue: str = "fit"
    max_iters: int = 30
    min_iters: int = 3
    patience: int = 3
    tol: float = 1e-3
    budget_ms: float | None = None
    overshoot_decay: float = 0.5
    edge_bias_px: float = 0.0
    adapt_edge_bias: bool = True
    lost_iou: float = 0.5
    lag_iou_drop: float = 0.03
    contour_iters: int = 12
    search_px: int = 32
    thin_radius_px: int = 3
    thin_keep_px: int = 3
    image_shift: bool = True
    start_sigma_m: float | None = 0.005
    start_sigma_deg: float = 0.8
    start_gate: float = 50.0

    def __post_init__(self) -> None:
        least = 0 if self.contour_iters > 0 else 1  # without the contour alignment a frame needs AdamW steps
        if self.iters != "auto" and (not isinstance(self.iters, int) or self.iters < least):
            raise _bad("iters", f"must be 'auto' or at least {least}, got {self.iters!r}")
        if self.mode not in MODES:
            raise _bad("mode", f"{self.mode!r} is unknown; use adaptive, fixed or fixed-aggressive")
        if self.predict not in PREDICTIONS:
            raise _bad("predict", f"{self.predict!r} is unknown; use one of {', '.join(PREDICTIONS)}")
        if self.regime_cue not in REGIME_CUES:
            raise _bad("regime_cue", f"{self.regime_cue!r} is unknown; use one of {', '.join(REGIME_CUES)}")
        for name in ("alpha", "beta"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise _bad(name, f"must be in [0, 1], got {getattr(self, name)}")
        if not 1 <= self.min_iters <= self.max_iters:
            raise TrackConfigError(
                f"need 1 <= `min_iters` <= `max_iters`, got {self.min_iters}, {self.max_iters}",
                param=("min_iters", "max_iters"),
            )
        if self.patience < 1:
            raise _bad("patience", f"must be at least 1, got {self.patience}")
        if not 0.0 <= self.tol < 1.0:
            raise _bad("tol", f"must be in [0, 1), got {self.tol}")
        if not 0.0 < self.overshoot_decay <= 1.0:
            raise _bad("overshoot_decay", f"must be in (0, 1], got {self.overshoot_decay}")
        if self.budget_ms is not None and not self.budget_ms > 0:
            raise _bad("budget_ms", f"must be positive, got {self.budget_ms}")
        if not abs(self.edge_bias_px) <= 3.0:
            raise _bad("edge_bias_px", f"must be within ±3 px, got {self.edge_bias_px}")
        if self.contour_iters < 0:
            raise _bad("contour_iters", f"must be at least 0, got {self.contour_iters}")
        if self.search_px < 1:
            raise _bad("search_px", f"must be at least 1, got {self.search_px}")
        for name in ("thin_radius_px", "thin_keep_px"):
            if getattr(self, name) < 0:
                raise _bad(name, f"must not be negative, got {getattr(self, name)}")
        if self.start_sigma_m is not None and not self.start_sigma_m > 0:
            raise _bad("start_sigma_m", f"must be positive or None, got {self.start_sigma_m}")
        for name in ("start_sigma_deg", "start_gate"):
            if not getattr(self, name) > 0:
                raise _bad(name, f"must be positive, got {getattr(self, name)}")
        if not 0.0 <= self.lost_iou < 1.0:
            raise _bad("lost_iou", f"must be in [0, 1), got {self.lost_iou}")
        if not 0.0 < self.lag_iou_drop < 1.0:
            raise _bad("lag_iou_drop", f"must be in (0, 1), got {self.lag_iou_drop}")

    @property
    def cap(self) -> int:
        """The most AdamW steps a frame may take."""
        return self.max_iters if self.iters == "auto" else int(self.iters)


TRACKER_DEFAULTS = TrackerConfig()


def bias_at_render_width(config: TrackerConfig, measured_width: int | None, render_width: int) -> TrackerConfig:
    """``config`` with its ``edge_bias_px``, measured in images ``measured_width`` pixels wide (a calibration's
    render width; ``None``: already the render's), in the render's pixels."""
    if not measured_width or not config.edge_bias_px or measured_width == render_width:
        return config
    return replace(config, edge_bias_px=config.edge_bias_px * render_width / measured_width)


#: the paper's tracker: 5 iterations from the previous pose, regimes from consecutive masks, no bias compensation
#: (nor a held start)
PAPER = TrackerConfig(
    iters=5,
    predict="none",
    regime_cue="masks",
    adapt_edge_bias=False,
    contour_iters=0,
    thin_radius_px=0,
    image_shift=False,
    start_sigma_m=None,
)

#: the real-time setting: the robust tracker with at most 3 contour steps and no AdamW step per frame, 30 frames/s
#: of optimisation or more at 960x540 with the built-in model on 2 cores (``bench/track.py --part speed``: 46.0 and
#: 49.9 on 2026-12-23; 27.5 and 34.3 on a day the machine ran at half its usual speed); a step count, not a time
#: budget, so that its poses do not depend on the machine's load (``--budget-ms`` guarantees a rate)
REALTIME = replace(TRACKER_DEFAULTS, contour_iters=3, iters=0)

#: ablations of the robust tracker: each part switched off alone (``bench/track.py --part ablation``)
ABLATIONS: dict[str, TrackerConfig] = {
    "no-prediction": replace(TRACKER_DEFAULTS, predict="none"),
    "mask-regime": replace(TRACKER_DEFAULTS, regime_cue="masks"),
    "no-edge-bias": replace(TRACKER_DEFAULTS, adapt_edge_bias=False),
    "no-contour": replace(TRACKER_DEFAULTS, contour_iters=0),
    # the contour alignment off, and the AdamW steps it saves spent instead (until the loss stops improving)
    "no-contour-auto-iters": replace(TRACKER_DEFAULTS, contour_iters=0, iters="auto"),
    "no-thin-suppression": replace(TRACKER_DEFAULTS, thin_radius_px=0),
    "no-image-shift": replace(TRACKER_DEFAULTS, image_shift=False),
    "no-start-hold": replace(TRACKER_DEFAULTS, start_sigma_m=None),
}
