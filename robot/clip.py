"""One text-annotated motion clip: what datasets hold and motion libraries produce."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robotmdm.robot.motion import MOTION_FPS


@dataclass
class Clip:
    """One text-annotated motion clip."""

    features: np.ndarray
    """(n, 47) float32 motion features (robot/motion.py)."""
    captions: list[str]
    """Text descriptions (3 or more for the procedural library)."""
    split: str
    """'train', 'val' or 'test'."""
    meta: dict[str, Any] = field(default_factory=dict)
    """family, params, defects (list of str), source, clip_id; never given to models."""
    fps: float = MOTION_FPS
    """Frame rate [Hz]."""

    @property
    def n_frames(self) -> int:
        return int(self.features.shape[0])

    @property
    def duration_s(self) -> float:
        return self.n_frames / self.fps
