"""Scalars of every iteration to CSV (``metrics.csv``) and TensorBoard (``tb/``), grouped by
prefix: ``rewards/``, ``charts/``, ``losses/``, ``values/``, ``perf/``.

Every key ever logged is a column: a key that first appears in a later iteration (an episode
statistic once the first episode ends, an evaluation every few minutes) widens the header, and
the rows written before it get an empty cell there.
"""

from __future__ import annotations

import csv
from pathlib import Path

from torch.utils.tensorboard import SummaryWriter


class RunLogger:
    def __init__(self, out_dir: str | Path, keep_through: int = 0) -> None:
        """``keep_through``: the env steps a resumed run's checkpoint had. Rows logged after it (by
        a session killed between two checkpoints) are dropped from the CSV and hidden in
        TensorBoard: those iterations are trained again, and a curve must not double back."""
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.csv_path = self.out_dir / "metrics.csv"
        self.writer = SummaryWriter(str(self.out_dir / "tb"), purge_step=keep_through + 1)
        self._columns: list[str] = []
        if self.csv_path.is_file() and self.csv_path.stat().st_size:  # resumed run: keep appending
            with open(self.csv_path, newline="") as f:
                reader = csv.DictReader(f)
                rows, columns = list(reader), list(reader.fieldnames)
            kept = [row for row in rows if float(row["env_steps"]) <= keep_through]
            if len(kept) < len(rows):
                self._rewrite(columns, kept)
            self._columns = columns

    def log(self, step: int, scalars: dict[str, float]) -> None:
        row = {"env_steps": step, **scalars}
        new = [key for key in row if key not in self._columns]
        if new:
            self._widen(self._columns + new)
        with open(self.csv_path, "a", newline="") as f:
            csv.DictWriter(f, self._columns, restval="").writerow(row)
        for key, value in scalars.items():
            self.writer.add_scalar(key, value, step)

    def _widen(self, columns: list[str]) -> None:
        """Rewrite the CSV under a wider header (rare: only when a new key appears)."""
        rows = []
        if self._columns and self.csv_path.is_file():
            with open(self.csv_path, newline="") as f:
                rows = list(csv.DictReader(f))
        self._rewrite(columns, rows)
        self._columns = columns

    def _rewrite(self, columns: list[str], rows: list[dict[str, str]]) -> None:
        tmp = self.csv_path.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, columns, restval="")
            writer.writeheader()
            writer.writerows(rows)
        tmp.replace(self.csv_path)

    def close(self) -> None:
        self.writer.close()
