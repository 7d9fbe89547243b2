"""Annotated tiles of tracked motions: the tracking errors as caption text, labelled still rows.

Drawing only: the simulation that produces the errors and states belongs to the application layer
(``learn.app.compare``); this module turns its numbers into captions and pictures.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robotmdm.render.video import Caption, contact_sheet, draw_text

SIM_GHOST_OFFSET = (0.0, 0.6, 0.0)
"""Where the reference ghost stands next to the simulated robot [m] (0.6 m to its left)."""

ERROR_LABELS = {
    "root_lin_vel_mps": ("v", "m/s", 2),
    "root_ang_vel_radps": ("w", "rad/s", 2),
    "root_rot_deg": ("rot", "deg", 1),
    "upper_dof_deg": ("up", "deg", 1),
    "lower_dof_deg": ("low", "deg", 1),
}
"""Short caption label, unit and decimals of each Table-3 tracking error."""


def errors_text(errors: dict[str, float], fell: bool = False, fall_time_s: float | None = None) -> str:
    """One caption line of the tracking errors, e.g. 'v 0.12 m/s  w 0.30 rad/s  rot 8.5 deg ...'."""
    parts = []
    for key, (label, unit, digits) in ERROR_LABELS.items():
        if key in errors:
            parts.append(f"{label} {errors[key]:.{digits}f} {unit}")
    if fell:
        parts.append("FELL" + (f" at {fall_time_s:.1f} s" if fall_time_s is not None else ""))
    return "  ".join(parts)


@dataclass
class TrackCaption(Caption):
    """A caption with a leading line of extra text (e.g. the tracking errors)."""

    extra: str = ""

    def text(self, t: float) -> str:
        base = super().text(t)
        return f"{self.extra}  |  {base}" if self.extra else base


def still_rows(tiles: list[np.ndarray], labels: list[str], k: int, gap: int = 6) -> np.ndarray:
    """One labelled contact-sheet row per tile (n_i, H, W, 3): k frames evenly spaced in time,
    rows stacked top to bottom with white gaps. Returns (rows H + gaps, k W + gaps, 3) uint8."""
    rows = []
    for frames, label in zip(tiles, labels, strict=True):
        idx = np.round(np.linspace(0, frames.shape[0] - 1, k)).astype(int)
        rows.append(draw_text(contact_sheet(frames[idx]), label, where="top"))
    width = max(r.shape[1] for r in rows)
    out = np.full((sum(r.shape[0] for r in rows) + gap * (len(rows) - 1), width, 3), 255, dtype=np.uint8)
    y = 0
    for r in rows:
        out[y : y + r.shape[0], : r.shape[1]] = r
        y += r.shape[0] + gap
    return out


def tile_label(name: str, kind: str, realism: float | None) -> str:
    return f"{name} {kind}" + (f"  Realism {realism:.2f}" if realism is not None else "")
