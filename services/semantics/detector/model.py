"""A detection model from a local file: a TorchScript module, e.g. a YOLO or Faster R-CNN
exported with its post-processing (``torch.jit.script``/``trace`` + ``torch.jit.save``).

The contract of the file: called with a float32 tensor 1x3xHxW (RGB, 0-1) it returns an Nx6
tensor (or a tuple whose first item is one) of ``x0, y0, x1, y1, score, class index`` in the
input's pixels. Class names come from ``model.classes`` or from ``<path>.classes.json`` (a JSON
list) beside the file. Nothing is downloaded: without the file, or with a model whose output
breaks this contract, ``load_model`` raises one ``DetectorError`` that says what is missing.
torch is imported only here, and only when this backend is chosen.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from typing import Any

import numpy as np

from services.semantics.detector.base import Detector, DetectorError, PestDetection, check_inputs
from services.semantics.detector.config import ModelConfig


def class_names(config: ModelConfig) -> tuple[str, ...]:
    """The model's class names: the config's, else the JSON list beside the file."""
    if config.classes:
        return tuple(config.classes)
    side = Path(config.path + ".classes.json")
    if not side.is_file():
        raise DetectorError(f"the model backend needs its class names: set model.classes or write {side} "
                            "(a JSON list, one name per class index)")
    try:
        names = json.loads(side.read_text())
    except (OSError, ValueError) as exc:
        raise DetectorError(f"cannot read the class names in {side}: {exc}") from None
    if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names):
        raise DetectorError(f"{side} must hold a non-empty JSON list of class names")
    return tuple(names)


def load_model(config: ModelConfig) -> "ModelDetector":
    """The model backend, or one ``DetectorError`` naming what is missing (path, file, torch)."""
    if not config.path:
        raise DetectorError("the model backend needs model.path, a local TorchScript file "
                            "(x0 y0 x1 y1 score class per row); nothing is downloaded at run time")
    path = Path(config.path)
    if not path.is_file():
        raise DetectorError(f"the model backend cannot start: no model file at {path}")
    names = class_names(config)
    if importlib.util.find_spec("torch") is None:
        raise DetectorError("the model backend needs torch: pip install 'stembot[gpu]' (or torch alone)")
    import torch

    try:
        module = torch.jit.load(str(path), map_location=config.device)
    except Exception as exc:  # torch raises RuntimeError, ValueError, pickle errors ...
        raise DetectorError(f"cannot load {path} as TorchScript: {type(exc).__name__}: {exc}") from None
    module.eval()
    return ModelDetector(module, names, config)


class ModelDetector(Detector):
    """Runs a loaded TorchScript detector; the surface depth of each box is the median valid
    depth inside it, as the node's fusion expects."""

    name = "model"

    def __init__(self, module: Any, classes: tuple[str, ...], config: ModelConfig) -> None:
        self.module = module
        self.classes = tuple(classes)
        self.config = config

    def detect(self, rgb, depth_m, intrinsics) -> list[PestDetection]:
        import torch

        check_inputs(rgb, depth_m, intrinsics)
        x = torch.from_numpy(np.ascontiguousarray(rgb)).to(self.config.device)
        x = x.permute(2, 0, 1)[None].float() / 255.0
        with torch.no_grad():
            out = self.module(x)
        if isinstance(out, (tuple, list)):
            out = out[0]
        rows = out.detach().cpu().numpy() if hasattr(out, "detach") else np.asarray(out)
        if rows.ndim != 2 or rows.shape[1] != 6:
            raise DetectorError(f"the model returned shape {tuple(rows.shape)}; the contract is Nx6 "
                                "(x0, y0, x1, y1, score, class)")
        H, W = rgb.shape[:2]
        z = np.asarray(depth_m, np.float32) if depth_m is not None else None
        found = []
        for x0, y0, x1, y1, score, cls in rows.astype(float):
            if not np.isfinite([x0, y0, x1, y1, score, cls]).all() or score < self.config.min_score:
                continue
            ci = int(round(cls))
            if not 0 <= ci < len(self.classes):
                raise DetectorError(f"the model returned class index {ci}; it has {len(self.classes)} class names")
            x0, x1 = sorted((min(max(x0, 0.0), W), min(max(x1, 0.0), W)))
            y0, y1 = sorted((min(max(y0, 0.0), H), min(max(y1, 0.0), H)))
            depth = 0.0
            if z is not None:
                patch = z[int(y0):max(int(np.ceil(y1)), int(y0) + 1), int(x0):max(int(np.ceil(x1)), int(x0) + 1)]
                good = patch[patch > 0]
                depth = float(np.median(good)) if good.size else 0.0
            size = max(x1 - x0, y1 - y0) * depth / intrinsics.fx if depth > 0 else 0.0
            found.append(PestDetection(self.classes[ci], (x0, y0, x1, y1), float(min(max(score, 0.0), 1.0)),
                                       depth, size))
        return found
