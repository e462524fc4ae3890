"""Tracker parameters (no heavy imports: the CLI reads the defaults for its ``--help``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Mode = Literal["adaptive", "fixed", "fixed-aggressive"]
MODES = ("adaptive", "fixed", "fixed-aggressive")
#: how a frame's start pose is chosen: the previous pose (the paper), or also a constant-velocity guess
PREDICTIONS = ("none", "constant-velocity")

#: the plate of rtd synth's tag (9 cm square, 4 mm thick), the default of ``rtd track --tag-plate``
DEFAULT_PLATE_SIZE_M = 0.09
DEFAULT_PLATE_THICKNESS_M = 0.004


@dataclass(frozen=True)
class TrackerConfig:
    """Tracker parameters (recorded in a run's meta.json).

    ``alpha`` / ``beta``: Tversky weights of false positives (rendered, not segmented) and false negatives
    (segmented, not rendered); ``predict``: one of :data:`PREDICTIONS`.
    """

    iters: int = 5
    mode: Mode = "adaptive"
    alpha: float = 0.5
    beta: float = 0.5
    eps: float = 1e-6
    predict: str = "none"

    def __post_init__(self) -> None:
        if not isinstance(self.iters, int) or self.iters < 1:
            raise ValueError("iters must be at least 1")
        if self.mode not in MODES:
            raise ValueError(f"unknown mode {self.mode!r}; use adaptive, fixed or fixed-aggressive")
        if self.predict not in PREDICTIONS:
            raise ValueError(f"unknown prediction {self.predict!r}; use one of {', '.join(PREDICTIONS)}")
        for name in ("alpha", "beta"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")


TRACKER_DEFAULTS = TrackerConfig()
