"""Training logs: CSV files, TensorBoard scalars and a tqdm progress bar (rank 0 only).

- ``train.csv``: ``step, loss, lr, samples_per_s, elapsed_s`` every ``log_every`` steps;
- ``val.csv``: ``step`` and the validation metrics (``epe``, ``bad-1``, ...);
- ``tb/``: the same scalars for TensorBoard (``train/loss``, ``val/epe``, ...), when it is installed.

On resume at step ``s`` the CSV rows after ``s`` (written after the checkpoint by the interrupted run)
are dropped, so a resumed log reads as one uninterrupted curve.
"""

from __future__ import annotations

import csv
import math
import os
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any


class CSVLog:
    """Append rows of scalars to a CSV file; the columns are fixed by the first row written."""

    def __init__(self, path: Path, resume_step: int | None = None) -> None:
        self.path = Path(path)
        self.fields: list[str] | None = None
        if self.path.is_file():
            if resume_step is None:
                self.path.unlink()
            else:
                self._truncate_after(resume_step)

    def _truncate_after(self, step: int) -> None:
        with self.path.open(newline="") as f:
            rows = list(csv.DictReader(f))
            fields = list(rows[0].keys()) if rows else None
        kept = [r for r in rows if int(float(r["step"])) <= step]
        tmp = self.path.with_name(self.path.name + ".tmp")
        with tmp.open("w", newline="") as f:
            if fields:
                writer = csv.DictWriter(f, fieldnames=fields)
                writer.writeheader()
                writer.writerows(kept)
        os.replace(tmp, self.path)
        self.fields = fields

    def write(self, row: Mapping[str, Any]) -> None:
        new = self.fields is None
        if new:
            self.fields = list(row.keys())
        with self.path.open("a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.fields, extrasaction="ignore")
            if new:
                writer.writeheader()
            writer.writerow({k: _fmt(row.get(k)) for k in self.fields})


def _fmt(v: Any) -> Any:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.6g}"
    return v


def read_csv(path: str | os.PathLike[str]) -> list[dict[str, float]]:
    """Rows of a log written by :class:`CSVLog`, values as floats."""
    with Path(path).open(newline="") as f:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]


class TrainLogger:
    """CSV + TensorBoard + progress bar for one run directory; inactive on ranks other than 0.

    Args:
        out_dir: the run directory.
        total_steps: the last step (for the progress bar).
        start_step: the step the run starts (or resumes) at.
        resumed: keep existing logs up to ``start_step`` instead of starting them afresh.
        tensorboard, progress: enable those outputs.
        active: False on ranks other than 0 (then every method does nothing).
    """

    def __init__(
        self,
        out_dir: Path,
        total_steps: int,
        start_step: int = 0,
        *,
        resumed: bool = False,
        tensorboard: bool = True,
        progress: bool = True,
        active: bool = True,
    ) -> None:
        self.active = active
        self.tb = None
        self.bar = None
        if not active:
            return
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        keep = start_step if resumed else None
        self.train_csv = CSVLog(out_dir / "train.csv", keep)
        self.val_csv = CSVLog(out_dir / "val.csv", keep)
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError as exc:  # tensorboard is an optional extra
                warnings.warn(f"TensorBoard logging disabled: {exc}", stacklevel=2)
            else:
                self.tb = SummaryWriter(
                    log_dir=str(out_dir / "tb"), purge_step=start_step + 1 if resumed else None
                )
        if progress:
            from tqdm.auto import tqdm

            self.bar = tqdm(
                total=total_steps, initial=start_step, desc="train", unit="step", dynamic_ncols=True
            )

    def step(self, step: int, loss: float, lr: float, samples_per_s: float) -> None:
        """Advance the progress bar to ``step`` (1-based count of finished steps)."""
        if self.bar is not None:
            self.bar.n = step
            self.bar.set_postfix(
                loss=f"{loss:.3f}", lr=f"{lr:.2e}", samples_s=f"{samples_per_s:.2f}", refresh=False
            )
            self.bar.refresh()

    def log_train(self, row: Mapping[str, Any]) -> None:
        if not self.active:
            return
        self.train_csv.write(row)
        if self.tb is not None:
            for k, v in row.items():
                if k != "step" and isinstance(v, (int, float)):
                    self.tb.add_scalar(f"train/{k}", v, int(row["step"]))

    def log_val(self, step: int, metrics: Mapping[str, float]) -> None:
        if not self.active:
            return
        self.val_csv.write({"step": step, **metrics})
        if self.tb is not None:
            for k, v in metrics.items():
                self.tb.add_scalar(f"val/{k}", v, step)
            self.tb.flush()
        if self.bar is not None:
            self.bar.write(f"step {step}: " + ", ".join(f"{k} {v:.4g}" for k, v in metrics.items()))

    def message(self, text: str) -> None:
        if not self.active:
            return
        if self.bar is not None:
            self.bar.write(text)
        else:
            print(text, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        if self.tb is not None:
            self.tb.close()
