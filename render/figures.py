"""Paper figures and tables from evaluation results: Fig. 3 (Realism histogram and CCDF), Tables 2 and 3.

Entry point: :func:`make_figures` (the ``robotmdm figures`` command). Every input is a JSON file;
the schemas, checked on load (any problem is an :class:`InputError` naming the file):

Realism (Fig. 3), one list of per-motion Realism values per named set (any number of sets; the
paper compares "MDM" and "RobotMDM" on 10,000 motions each)::

    {"sets": {"MDM": [5.1, 4.8, ...], "RobotMDM": [6.0, 5.7, ...]}}

Table 2 (text-to-motion metrics, DESIGN.md), one object per row; the rows ``Dataset``, ``MDM``,
``PhysDiff``, ``RobotMDM`` come first in that order, any other row after them in file order::

    {"rows": {"MDM": {"r_precision_top3": {"mean": 0.61, "ci95": 0.004},
                      "fid": [0.52, 0.03],
                      "multimodal_dist": "not run", ...}, ...},
     "note": "optional line printed under the table"}

Table 3 (tracking errors over simulated episodes), rows ``MDM`` and ``RobotMDM`` first, the same
cell format; columns are the keys of ``kernels.tracking.ERROR_TERMS`` plus ``fall_rate``::

    {"rows": {"MDM": {"root_lin_vel_mps": {"mean": 0.12, "ci95": 0.01}, ...}, ...},
     "fall_rate_by_cause": {"MDM": {"nonfoot_contact": {"mean": 0.01, "ci95": 0.004}, ...}, ...}}

``fall_rate_by_cause`` (optional; keys of ``kernels.tracking.TERMINATION_CAUSES``) is the fraction of
episodes with at least one termination of that cause, printed as a second table.

A cell is ``{"mean": x, "ci95": y}`` (``ci95``: half-width of the 95% interval, may be null),
``[mean, ci95]`` (what ``learn.evaluation.metrics.replicate`` returns, saved as JSON), or the marker
``"not run"`` / ``null``; a missing row or column reads as "not run". Unknown columns are errors.
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robotmdm.robot.errors import InputError
from robotmdm.robot.fileio import atomic_write_bytes

NOT_RUN = "not run"
"""Marker of a metric that was not evaluated (JSON string, or null)."""

TABLE2_ROWS = ("Dataset", "MDM", "PhysDiff", "RobotMDM")
"""Standard rows of Table 2, in the paper's order."""
TABLE2_COLUMNS = (
    ("r_precision_top3", "R-precision top-3 ↑"),
    ("fid", "FID ↓"),
    ("multimodal_dist", "MultiModal dist ↓"),
    ("diversity", "Diversity →"),
    ("multimodality", "MultiModality ↑"),
    ("realism", "Realism ↑"),
)
"""(JSON key, header) of Table 2's columns; keys as ``learn.evaluation.metrics.protocol_metrics`` names them."""
TABLE3_ROWS = ("MDM", "RobotMDM")
"""Standard rows of Table 3."""
TABLE3_COLUMNS = (
    ("root_lin_vel_mps", "Root lin. vel. [m/s] ↓"),
    ("root_ang_vel_radps", "Root ang. vel. [rad/s] ↓"),
    ("root_rot_deg", "Root rot. [deg] ↓"),
    ("upper_dof_deg", "Upper DoFs [deg] ↓"),
    ("lower_dof_deg", "Lower DoFs [deg] ↓"),
    ("fall_rate", "Fall rate ↓"),
)
"""(JSON key, header) of Table 3's columns; keys as ``kernels.tracking.ERROR_TERMS`` plus ``fall_rate``."""
FALL_CAUSE_COLUMNS = (
    ("nonfoot_contact", "Non-foot ground contact"),
    ("nan_reset", "NaN reset"),
    ("height_error", "Root height error > 0.25 m"),
    ("rotation_error", "Root tilt error > 1 rad"),
)
"""(JSON key, header) of the falls-by-cause table; keys as ``kernels.tracking.TERMINATION_CAUSES``."""


@dataclass
class Cell:
    """One table entry: mean and 95% half-width, or not run (``mean`` None)."""

    mean: float | None = None
    ci95: float | None = None

    def text(self, digits: int = 3) -> str:
        if self.mean is None:
            return NOT_RUN
        m = _fmt(self.mean, digits)
        return m if self.ci95 is None else f"{m} ± {_fmt(self.ci95, digits)}"


def _fmt(x: float, digits: int) -> str:
    if x != 0 and (abs(x) >= 10**5 or abs(x) < 10 ** (-digits)):
        return f"{x:.{digits - 1}e}"
    return f"{x:.{digits}f}"


# ----------------------------------------------------------------------------------------------
# Loading and checking
# ----------------------------------------------------------------------------------------------
def read_json(path: str | Path, what: str) -> dict:
    """A JSON object from ``path``; missing, unreadable or non-object files are InputErrors."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: {what} file not found")
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise InputError(f"{path}: not a readable JSON file ({err})") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object at the top level, got {type(data).__name__}")
    return data


def _number(x, where: str, allow_none: bool = False) -> float | None:
    if x is None and allow_none:
        return None
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise InputError(f"{where}: expected a finite number, got {x!r}")
    return float(x)


def parse_cell(x, where: str) -> Cell:
    """A cell from its JSON form (see the module docstring)."""
    if x is None or (isinstance(x, str) and x.strip().lower() == NOT_RUN):
        return Cell()
    if isinstance(x, dict):
        unknown = set(x) - {"mean", "ci95"}
        if "mean" not in x or unknown:
            raise InputError(f"{where}: expected {{'mean': x, 'ci95': y}}, got keys {sorted(x)}")
        if x["mean"] is None:
            return Cell()
        return Cell(_number(x["mean"], f"{where}.mean"), _number(x.get("ci95"), f"{where}.ci95", allow_none=True))
    if isinstance(x, (list, tuple)) and len(x) == 2:
        return Cell(_number(x[0], f"{where}[0]"), _number(x[1], f"{where}[1]", allow_none=True))
    if isinstance(x, (int, float)) and not isinstance(x, bool):
        return Cell(_number(x, where))
    raise InputError(f"{where}: expected {{'mean': x, 'ci95': y}}, [mean, ci95] or {NOT_RUN!r}, got {x!r}")


def load_table(
    path: str | Path,
    rows: tuple[str, ...],
    columns: tuple[tuple[str, str], ...],
    what: str,
    key: str = "rows",
    data: dict | None = None,
) -> tuple[dict[str, dict[str, Cell]], str]:
    """Rows {name: {column key: Cell}} of the table ``key`` of a JSON (standard rows first) and its
    note; ``data``: the file's object when already read (``path`` then only names it in errors)."""
    data = read_json(path, what) if data is None else data
    raw = data.get(key)
    if not isinstance(raw, dict):
        raise InputError(f"{path}: expected {{{key!r}: {{row name: {{column: cell}}}}}}, no {key!r} object")
    keys = [k for k, _ in columns]
    out: dict[str, dict[str, Cell]] = {}
    for name in list(rows) + [r for r in raw if r not in rows]:
        row = raw.get(name)
        if row is None or (isinstance(row, str) and row.strip().lower() == NOT_RUN):
            row = {}
        if not isinstance(row, dict):
            raise InputError(f"{path}: row {name!r}: expected an object {{column: cell}}, got {row!r}")
        unknown = sorted(set(row) - set(keys))
        if unknown:
            raise InputError(f"{path}: row {name!r}: unknown column(s) {', '.join(unknown)}; known: {', '.join(keys)}")
        out[name] = {k: parse_cell(row.get(k), f"{path}: {name}.{k}") for k in keys}
    note = data.get("note", "")
    if not isinstance(note, str):
        raise InputError(f"{path}: 'note' must be a string")
    return out, note


def load_realism(path: str | Path) -> dict[str, np.ndarray]:
    """{set name: finite Realism values (n,)} from a Fig. 3 JSON (see the module docstring)."""
    data = read_json(path, "realism")
    sets = data.get("sets")
    if not isinstance(sets, dict) or not sets:
        raise InputError(f"{path}: expected {{'sets': {{name: [values...]}}}} with at least one set")
    out = {}
    for name, values in sets.items():
        if not isinstance(values, list) or not values:
            raise InputError(f"{path}: set {name!r}: expected a non-empty list of numbers")
        try:
            v = np.asarray(values, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(f"{path}: set {name!r}: expected a list of numbers") from None
        if v.ndim != 1 or not np.isfinite(v).all():
            raise InputError(f"{path}: set {name!r}: values must be finite numbers in a flat list")
        out[str(name)] = v
    return out


# ----------------------------------------------------------------------------------------------
# Fig. 3
# ----------------------------------------------------------------------------------------------
def ccdf(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Complementary CDF: the distinct values x (ascending) and P(R >= x) at each, non-increasing.

    P(R >= x_i) = #{v >= x_i} / n, so the first entry is 1 and the last 1 / n times its count.
    """
    v = np.sort(np.asarray(values, dtype=np.float64))
    x = np.unique(v)
    p = (v.size - np.searchsorted(v, x, side="left")) / v.size
    return x, p


def histograms(sets: dict[str, np.ndarray], bins: int = 40) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Shared bin edges (bins + 1,) over every set and each set's density (bins,) (integrates to 1)."""
    allv = np.concatenate(list(sets.values()))
    lo, hi = float(allv.min()), float(allv.max())
    if hi <= lo:
        lo, hi = lo - 0.5, hi + 0.5
    edges = np.linspace(lo, hi, bins + 1)
    return edges, {k: np.histogram(v, bins=edges, density=True)[0] for k, v in sets.items()}


def plot_realism(
    sets: dict[str, np.ndarray], out: str | Path, width: int = 1200, height: int = 450, dpi: int = 100, bins: int = 40
) -> Path:
    """Fig. 3: histogram (left) and CCDF (right) of Realism per set, a PNG of exactly width x height px."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure  # no pyplot: no global state, no GUI backend

    if width < 100 or height < 100:
        raise InputError(f"figure size: at least 100 x 100 px, got {width} x {height}")
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    ax_h, ax_c = fig.subplots(1, 2)
    edges, dens = histograms(sets, bins)
    for k, (name, v) in enumerate(sets.items()):
        color = f"C{k}"
        ax_h.stairs(dens[name], edges, fill=True, alpha=0.35, color=color)
        ax_h.stairs(dens[name], edges, color=color, label=f"{name} (n = {v.size}, mean {v.mean():.2f})")
        x, p = ccdf(v)
        ax_c.step(np.r_[x[0], x], np.r_[1.0, p], where="post", color=color, label=name)
    ax_h.set_xlabel("Realism")
    ax_h.set_ylabel("density")
    ax_h.set_title("Histogram of Realism")
    ax_h.legend(fontsize="small")
    ax_c.set_xlabel("Realism r")
    ax_c.set_ylabel("P(Realism ≥ r)")
    ax_c.set_ylim(0.0, 1.02)
    ax_c.set_title("CCDF of Realism")
    ax_c.grid(alpha=0.3)
    ax_c.legend(fontsize="small")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return atomic_write_bytes(out, buf.getvalue())


# ----------------------------------------------------------------------------------------------
# Tables
# ----------------------------------------------------------------------------------------------
def table_markdown(
    rows: dict[str, dict[str, Cell]], columns: tuple[tuple[str, str], ...], title: str, note: str = "", digits: int = 3
) -> str:
    """A GitHub markdown table: one line per row, cells 'mean ± ci95' or 'not run'."""
    lines = [f"**{title}**", "", "| | " + " | ".join(h for _, h in columns) + " |"]
    lines.append("|---|" + "---:|" * len(columns))
    for name, cells in rows.items():
        lines.append(f"| {name} | " + " | ".join(cells[k].text(digits) for k, _ in columns) + " |")
    if note:
        lines += ["", note]
    return "\n".join(lines) + "\n"


def table2_markdown(path: str | Path) -> str:
    """Table 2 (text-to-motion metrics, mean ± 95% interval) as markdown from its JSON."""
    rows, note = load_table(path, TABLE2_ROWS, TABLE2_COLUMNS, "Table 2")
    return table_markdown(rows, TABLE2_COLUMNS, "Table 2: text-to-motion metrics (mean ± 95% interval)", note)


def table3_markdown(path: str | Path) -> str:
    """Table 3 (tracking errors in simulation, mean ± 95% interval) as markdown from its JSON."""
    data = read_json(path, "Table 3")
    rows, note = load_table(path, TABLE3_ROWS, TABLE3_COLUMNS, "Table 3", data=data)
    text = table_markdown(rows, TABLE3_COLUMNS, "Table 3: tracking errors in simulation (mean ± 95% interval)", note)
    if "fall_rate_by_cause" in data:
        causes, _ = load_table(path, TABLE3_ROWS, FALL_CAUSE_COLUMNS, "Table 3", key="fall_rate_by_cause", data=data)
        title = "Falls by cause: fraction of episodes with a termination of that cause (mean ± 95% interval)"
        text += "\n" + table_markdown(causes, FALL_CAUSE_COLUMNS, title)
    return text


def make_figures(
    out_dir: str | Path,
    realism: str | Path | None = None,
    table2: str | Path | None = None,
    table3: str | Path | None = None,
    width: int = 1200,
    height: int = 450,
) -> list[Path]:
    """``robotmdm figures``: write fig3_realism.png, table2.md and table3.md (those whose input is
    given) into ``out_dir``; returns the paths written. Inputs are all checked before any write."""
    if realism is None and table2 is None and table3 is None:
        raise InputError("figures: give at least one of --realism, --table2, --table3")
    out_dir = Path(out_dir)
    sets = load_realism(realism) if realism is not None else None
    t2 = table2_markdown(table2) if table2 is not None else None
    t3 = table3_markdown(table3) if table3 is not None else None
    written = []
    if sets is not None:
        written.append(plot_realism(sets, out_dir / "fig3_realism.png", width, height))
    for text, name in ((t2, "table2.md"), (t3, "table3.md")):
        if text is not None:
            written.append(atomic_write_bytes(out_dir / name, text.encode()))
    return written


# ----------------------------------------------------------------------------------------------
# README still
# ----------------------------------------------------------------------------------------------
def library_sheet(
    out: str | Path,
    families: tuple[str, ...] = ("wave_one_hand", "kick_forward"),
    seed: int = 0,
    frames: int = 3,
    width: int = 320,
    height: int = 240,
    device: str | None = "cpu",
    azimuth: float = -50.0,
) -> Path:
    """A PNG with one contact-sheet row of ``frames`` frames (:func:`action_frames`) per clean library clip of
    ``families`` (clip k drawn from ``np.random.default_rng([seed, k])``), captioned with the clip's
    first caption; the README's picture."""
    from robotmdm.render.video import Caption, RenderConfig, contact_sheet, render_frames, write_png
    from robotmdm.robot.library import FAMILIES, generate_clip
    from robotmdm.robot.motion import Motion

    unknown = [f for f in families if f not in FAMILIES]
    if unknown:
        raise InputError(
            f"library_sheet: unknown famil(ies) {', '.join(unknown)}; known: {', '.join(sorted(FAMILIES))}"
        )
    from robotmdm.render.raycast import Lighting

    config = RenderConfig(
        width=width,
        height=height,
        device=device,
        camera_azimuth=azimuth,
        camera_distance=2.0,
        lighting=Lighting(light_azimuth_deg=azimuth - 40.0),  # the sun over the camera's shoulder
    )
    rows = []
    for k, fam in enumerate(families):
        g = generate_clip(fam, np.random.default_rng([seed, k]), defective=False, artifact=False)
        motion = Motion(features=g.solved.features, texts=g.captions[:1])
        idx = action_frames(motion.features, frames)
        rows.append(contact_sheet(render_frames(motion, config, caption=Caption(prompt=g.captions[0]), frames=idx)))
    gap = np.full((4, rows[0].shape[1], 3), 255, dtype=np.uint8)
    image = np.concatenate([x for r in rows for x in (r, gap)][:-1], axis=0)
    return write_png(image, out)


def action_frames(features: np.ndarray, k: int) -> np.ndarray:
    """k frame indices that show a motion's action: evenly spaced from where the joints first move
    (deviation ||q_t - q_0|| >= 25 % of its maximum) to the frame of the largest deviation."""
    from robotmdm.robot.motion import JOINT_POS

    q = np.asarray(features)[:, JOINT_POS]
    d = np.linalg.norm(q - q[0], axis=1)
    peak = int(np.argmax(d))
    start = int(np.argmax(d >= 0.25 * d[peak])) if d[peak] > 0 else 0
    start = min(start, peak)
    return np.unique(np.linspace(max(start - 3, 0) if k > 1 else peak, peak, k).round().astype(int))
