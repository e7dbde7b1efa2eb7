"""The run's metric log (`WORKDIR/metrics.jsonl`) and its loss-curve plot.

One JSON object per line. Train records: `{"step", "split": "train", "loss", <every loss
term>, "wall_time", "steps_per_s", "samples_per_s"}`, the loss values being means over the
steps since the previous train record. Validation records: `{"step", "split": "val",
<metric>: float | null, "wall_time"}`. `step` counts the optimizer updates done so far.
(Named `metrics_log` rather than `logging` so it never shadows the stdlib module.)
"""

from __future__ import annotations

import json
import math
import numbers
import os
import warnings
from collections.abc import Iterable, Mapping
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

METRICS_FILE = "metrics.jsonl"
LOSS_CURVES_FILE = "loss_curves.png"
# Keys the loop writes into every train record; a task's metric may not use them.
RECORD_KEYS = ("step", "split", "wall_time", "steps_per_s", "samples_per_s")


def read_metrics(path: str | os.PathLike) -> list[dict]:
    """All records of a metrics.jsonl file (an empty list when it does not exist)."""
    path = Path(path)
    if not path.exists():
        return []
    records = []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError as err:
            raise ValueError(f"{path}:{lineno} is not a JSON object: {line[:80]!r}") from err
    return records


class MetricsWriter:
    """Appends records to metrics.jsonl; a no-op writer when `enabled` is False (processes
    other than 0)."""

    def __init__(self, path: str | os.PathLike, *, enabled: bool = True):
        self.path = Path(path)
        self.enabled = enabled

    def write(self, record: Mapping) -> None:
        """Append one record (non-finite floats are written as null)."""
        if not self.enabled:
            return
        clean = {k: _json_value(k, v) for k, v in record.items()}
        with self.path.open("a") as f:
            f.write(json.dumps(clean, allow_nan=False) + "\n")

    def truncate_after(self, step: int) -> int:
        """Drop the records with `step > step` (written after the checkpoint a run resumes
        from, so the log matches an uninterrupted run). Returns how many were dropped."""
        if not self.enabled or not self.path.exists():
            return 0
        text = self.path.read_text()
        torn = 0
        if text and not text.endswith("\n"):
            # The last append was cut short (a full disk, a kill): that record is newer than
            # every checkpoint, so it is dropped like the other records of the lost steps.
            # A bad line anywhere else still fails in read_metrics.
            head, _, tail = text.rpartition("\n")
            try:
                json.loads(tail)
            except ValueError:
                warnings.warn(f"{self.path}: dropping a torn last line {tail[:60]!r}", stacklevel=2)
                self.path.write_text(head + "\n" if head else "")
                torn = 1
        records = read_metrics(self.path)
        kept = [r for r in records if r.get("step", 0) <= step]
        if torn:
            self.path.write_text("".join(json.dumps(r, allow_nan=False) + "\n" for r in kept))
            return len(records) - len(kept) + torn
        if len(kept) != len(records):
            tmp = self.path.with_suffix(".jsonl.tmp")
            tmp.write_text("".join(json.dumps(r, allow_nan=False) + "\n" for r in kept))
            tmp.replace(self.path)
        return len(records) - len(kept)


def _json_value(key, v):
    if isinstance(v, bool | str) or v is None:
        return v
    if isinstance(v, numbers.Integral):
        return int(v)
    try:
        v = float(v)  # numpy / jax scalars too
    except (TypeError, ValueError) as err:
        raise TypeError(
            f"metric {key!r} must be a number, a string or None, received {type(v).__name__}"
        ) from err
    return v if math.isfinite(v) else None


def plot_loss_curves(records: Iterable[Mapping], path: str | os.PathLike) -> None:
    """Every train loss term and every val metric vs step, one panel each, to a PNG."""
    # The object-oriented Agg API, not pyplot: no global backend switch, no open figures.
    records = list(records)
    panels: dict[str, tuple[list, list]] = {}
    for r in records:
        split = r.get("split", "train")
        for k, v in r.items():
            if k in RECORD_KEYS or not isinstance(v, int | float) or isinstance(v, bool):
                continue
            name = k if split == "train" else f"{split}/{k}"
            xs, ys = panels.setdefault(name, ([], []))
            xs.append(r["step"])
            ys.append(v)
    ncols = min(3, max(1, len(panels)))
    nrows = max(1, math.ceil(len(panels) / ncols))
    # Fixed margins: a constrained layout costs more than the plotting itself.
    fig = Figure(figsize=(4.0 * ncols, 2.8 * nrows))
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.12, top=0.92, wspace=0.3, hspace=0.55)
    FigureCanvasAgg(fig)
    if not panels:
        fig.text(0.5, 0.5, "no metrics logged", ha="center", va="center")
    for i, (name, (xs, ys)) in enumerate(sorted(panels.items(), key=_panel_order)):
        ax = fig.add_subplot(nrows, ncols, i + 1)
        ax.plot(xs, ys, marker="." if len(xs) < 50 else None, color="C1" if "/" in name else "C0")
        ax.set_title(name)
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
    fig.savefig(path, dpi=100)


def _panel_order(item):
    name = item[0]
    # The total loss first, then the train terms, then the val metrics, each alphabetical.
    return ("/" in name, name != "loss", name)
