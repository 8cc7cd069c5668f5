"""Image files of a data-set folder: 16-bit depth, 8-bit colour, label and confidence PNGs, each
checked for the bit depth and channels the format fixes, so a wrong file fails by name."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

from common.datasets.format import CONFIDENCE_SCALE, DatasetError


def _imread(path: Path, flags: int) -> Optional[np.ndarray]:
    import cv2

    return cv2.imread(str(path), flags)


def _read_single_channel(path: Path, dtype: type, what: str, needs: str) -> np.ndarray:
    """One single-channel PNG of ``dtype``, or a ``DatasetError`` that says what it is instead."""
    import cv2

    img = _imread(path, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DatasetError(f"{path}: cannot read the {what} image")
    if img.dtype != dtype or img.ndim != 2:
        bits = img.dtype.itemsize * 8
        ch = 1 if img.ndim == 2 else img.shape[2]
        raise DatasetError(f"{path}: {what} images must be {needs}, this one is {bits}-bit with {ch} channel(s)")
    return img


def read_depth_png(path: Path) -> np.ndarray:
    return _read_single_channel(path, np.uint16, "depth", "16-bit single-channel PNGs")


def read_rgb_image(path: Path) -> np.ndarray:
    import cv2

    img = _imread(path, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DatasetError(f"{path}: cannot read the colour image")
    if img.dtype == np.uint8 and img.ndim == 2:  # a grey image: three equal channels
        return np.ascontiguousarray(np.repeat(img[:, :, None], 3, axis=2))
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] not in (3, 4):
        bits = img.dtype.itemsize * 8
        raise DatasetError(f"{path}: colour images must be 8-bit RGB, this one is {bits}-bit "
                           f"with shape {img.shape}")
    return np.ascontiguousarray(img[:, :, 2::-1])  # BGR(A) -> RGB


def read_label_png(path: Path) -> np.ndarray:
    img = _read_single_channel(path, np.uint8, "label", "8-bit single-channel PNGs (0 none, 1 traversable, "
                               "2 obstacle, 3 other)")
    if int(img.max(initial=0)) > 3:
        raise DatasetError(f"{path}: label value {int(img.max())} is not 0 none, 1 traversable, 2 obstacle "
                           "or 3 other")
    return img


def read_confidence_png(path: Path) -> np.ndarray:
    import cv2

    img = _imread(path, cv2.IMREAD_UNCHANGED)
    if img is None or img.ndim != 2 or img.dtype not in (np.uint8, np.uint16):
        raise DatasetError(f"{path}: confidence images must be 16-bit (or 8-bit) single-channel PNGs")
    scale = CONFIDENCE_SCALE if img.dtype == np.uint16 else 255.0
    return (img.astype(np.float32) / np.float32(scale)).astype(np.float32)


def write_labels(folder: Path, name: str, labels: np.ndarray,
                 confidence: Optional[np.ndarray] = None, confidence_folder: Optional[Path] = None) -> None:
    """``folder/<name>.png`` (8-bit ids 0-3) and, given, ``confidence_folder/<name>.png`` (16-bit)."""
    import cv2

    lab = np.asarray(labels)
    if lab.ndim != 2 or (lab.size and (lab.min() < 0 or lab.max() > 3)):
        raise DatasetError("labels must be an HxW image of ids 0 none, 1 traversable, 2 obstacle, 3 other")
    folder.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(folder / f"{name}.png"), lab.astype(np.uint8))
    if confidence is not None and confidence_folder is not None:
        confidence_folder.mkdir(parents=True, exist_ok=True)
        c = np.clip(np.nan_to_num(np.asarray(confidence, np.float64)), 0.0, 1.0) * CONFIDENCE_SCALE
        cv2.imwrite(str(confidence_folder / f"{name}.png"), np.rint(c).astype(np.uint16))
