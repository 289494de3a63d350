"""A CSV list of stereo pairs, for data in no benchmark layout.

Header: `left,right` plus optional `disparity`, `scale` (stored units per pixel of disparity, for
8-bit PNG ground truth) and `calib` (a KITTI or Middlebury calibration file). Relative paths are
resolved against the CSV's folder. Every row is checked when the manifest is opened.
"""

from __future__ import annotations

import csv
import io
import math
import os
from dataclasses import dataclass
from pathlib import Path

from mscv_viz.datasets.calibration import read_calib
from mscv_viz.datasets.kitti import check_shape
from mscv_viz.datasets.sample import StereoSample
from mscv_viz.errors import InputError
from mscv_viz.io.disparity import read_disparity
from mscv_viz.io.images import read_pair

REQUIRED_COLUMNS = ("left", "right")
OPTIONAL_COLUMNS = ("disparity", "scale", "calib")


@dataclass(frozen=True)
class ManifestRow:
    """One checked row; `line` is its line number in the CSV."""

    line: int
    left: Path
    right: Path
    disparity: Path | None = None
    scale: float | None = None
    calib: Path | None = None


class PairsManifest:
    """Pairs listed in a CSV: `len(m)`, `m[i]` -> StereoSample, `m.names` (left paths without suffix)."""

    name = "pairs"

    def __init__(self, csv_path: str | os.PathLike):
        self.csv_path = Path(csv_path)
        self.rows = self._parse()
        names = [
            r.left.relative_to(self.csv_path.parent).with_suffix("").as_posix()
            if r.left.is_relative_to(self.csv_path.parent)
            else r.left.stem
            for r in self.rows
        ]
        self.names = [n if names.count(n) == 1 else f"{n}@line{r.line}" for n, r in zip(names, self.rows, strict=True)]

    def _parse(self) -> list[ManifestRow]:
        path = self.csv_path
        try:
            text = path.read_bytes().decode("utf-8-sig")
        except FileNotFoundError:
            raise InputError(f"{path}: file not found") from None
        except (OSError, ValueError) as e:  # UnicodeDecodeError is a ValueError
            raise InputError(f"{path}: cannot read as UTF-8 text ({getattr(e, 'strerror', None) or e})") from None
        reader = csv.DictReader(io.StringIO(text))
        try:
            header = [h.strip().lower() for h in reader.fieldnames or []]
        except csv.Error as e:
            raise InputError(f"{path}: bad CSV header ({e})") from None
        missing = [c for c in REQUIRED_COLUMNS if c not in header]
        if missing:
            raise InputError(f"{path}: header needs columns 'left,right' (found {','.join(header)[:80]!r})")
        reader.fieldnames = header
        rows = []
        try:
            for record in reader:
                rows.append(self._row(record, reader.line_num))
        except csv.Error as e:
            raise InputError(f"{path}: line {reader.line_num}: bad CSV ({e})") from None
        if not rows:
            raise InputError(f"{path}: no pairs listed")
        return rows

    def _row(self, record: dict, line: int) -> ManifestRow:
        def cell(column: str) -> str:
            value = record.get(column)
            return value.strip() if isinstance(value, str) else ""

        def existing(column: str) -> Path | None:
            value = cell(column)
            if not value:
                if column in REQUIRED_COLUMNS:
                    raise InputError(f"{self.csv_path}: line {line}: empty '{column}' column")
                return None
            resolved = self.csv_path.parent / value
            try:
                ok = resolved.is_file()
            except (OSError, ValueError):
                ok = False
            if not ok:
                raise InputError(f"{self.csv_path}: line {line}: {column} file {value[:120]!r} not found")
            return resolved

        scale = None
        if cell("scale"):
            try:
                scale = float(cell("scale"))
            except ValueError:
                scale = math.nan
            if not (math.isfinite(scale) and scale > 0):
                raise InputError(
                    f"{self.csv_path}: line {line}: scale must be a positive number, got {cell('scale')[:40]!r}"
                )
        return ManifestRow(line, existing("left"), existing("right"), existing("disparity"), scale, existing("calib"))

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, index: int | str) -> StereoSample:
        i = self.names.index(index) if isinstance(index, str) else index
        row, name = self.rows[i], self.names[i]
        left, right = read_pair(row.left, row.right)
        disparity = None
        if row.disparity is not None:
            disparity = check_shape(read_disparity(row.disparity, row.scale), left.shape[:2], row.disparity)
        return StereoSample(
            name=f"{self.name}/{name}",
            left=left,
            right=right,
            disparity=disparity,
            calib=read_calib(row.calib) if row.calib is not None else None,
            left_path=row.left,
            right_path=row.right,
            meta={"dataset": self.name, "manifest": str(self.csv_path), "line": row.line},
        )
