"""Scalars of every iteration to CSV (``metrics.csv``) and TensorBoard (``tb/``), grouped by
prefix: ``rewards/``, ``charts/``, ``losses/``, ``values/``, ``perf/``."""

from __future__ import annotations

import csv
from pathlib import Path

from torch.utils.tensorboard import SummaryWriter


class RunLogger:
    def __init__(self, out_dir: str | Path) -> None:
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.csv_path = self.out_dir / "metrics.csv"
        self.writer = SummaryWriter(str(self.out_dir / "tb"))
        self._columns: list[str] | None = None
        if self.csv_path.is_file() and self.csv_path.stat().st_size:  # resumed run: keep appending
            with open(self.csv_path, newline="") as f:
                self._columns = next(csv.reader(f))

    def log(self, step: int, scalars: dict[str, float]) -> None:
        row = {"env_steps": step, **scalars}
        if self._columns is None:
            self._columns = list(row)
            with open(self.csv_path, "w", newline="") as f:
                csv.writer(f).writerow(self._columns)
        with open(self.csv_path, "a", newline="") as f:
            csv.writer(f).writerow([row.get(c, "") for c in self._columns])
        for key, value in scalars.items():
            self.writer.add_scalar(key, value, step)

    def close(self) -> None:
        self.writer.close()
