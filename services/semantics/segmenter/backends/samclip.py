"""The paper's segmenter: SAM's automatic masks, each named by CLIP zero-shot classification.

For each frame: SAM's automatic mask generator proposes masks from a grid of point prompts;
each mask's box (with a margin) is cropped, pixels outside the mask are greyed out, and CLIP
scores the crop against the vocabulary {leaves, trunk, sky, light, wall, curtain, grate}, each
class embedded as the mean of its prompt templates (Radford et al. 2021, sec. 3.1.4). A mask
is painted with its best class; masks whose best class is trunk or leaves are painted only
when that probability exceeds the gate (p > 0.90 in the paper), the background classes are
painted whatever their probability, so that they claim their pixels. Masks are painted from
the largest to the smallest, so a small confident part wins over the large mask around it.

torch, segment_anything and open_clip are imported lazily: the module imports without them,
and ``load_samclip`` says which package or which weight file is missing.
"""

from __future__ import annotations

import importlib.util
import pickle
from pathlib import Path
from typing import Any, Optional, Protocol, Sequence

import numpy as np

from services.semantics.segmenter.base import (CameraIntrinsics, SegmentationResult, Segmenter, SegmenterError,
                                                check_inputs)
from services.semantics.segmenter.config import SamClipConfig
from services.semantics.segmenter.vocabulary import NO_LABEL, VOCABULARY

GATED = ("trunk", "leaves")
OPENAI_MEAN = (0.48145466, 0.4578275, 0.40821073)
OPENAI_STD = (0.26862954, 0.26130258, 0.27577711)


class MaskGenerator(Protocol):
    """What SAM's ``SamAutomaticMaskGenerator`` offers: ``generate(rgb) -> [{"segmentation": HxW bool,
    "area": int, "bbox": [x, y, w, h], ...}]``."""

    def generate(self, image: np.ndarray) -> list[dict[str, Any]]: ...


def require_packages() -> None:
    """Raise ``SegmenterError`` naming the packages of this backend that are not installed
    (found without importing them: importing torch takes seconds)."""
    missing = [m for m in ("torch", "segment_anything", "open_clip") if importlib.util.find_spec(m) is None]
    if missing:
        raise SegmenterError(
            f"the samclip backend needs {', '.join(missing)}: pip install 'stembot[samclip]' "
            "(torch, torchvision, segment-anything, open-clip-torch)")


def expected_weights(config: SamClipConfig) -> list[Path]:
    """The checkpoint files ``load_samclip`` reads, in the order it reads them."""
    root = Path(config.weights_dir or ".")
    return [root / config.sam_checkpoint, root / config.clip_checkpoint]


def check_weights(config: SamClipConfig) -> list[Path]:
    """Return the checkpoint paths, or raise ``SegmenterError`` naming every missing file."""
    paths = expected_weights(config)
    if not config.weights_dir:
        raise SegmenterError(
            "samclip needs samclip.weights_dir, a local directory holding "
            f"{config.sam_checkpoint} (SAM {config.sam_model_type}) and {config.clip_checkpoint} "
            f"(open_clip {config.clip_model}); nothing is downloaded at run time")
    missing = [p for p in paths if not p.is_file()]
    if missing:
        raise SegmenterError(
            "samclip cannot start: missing " + ", ".join(str(p) for p in missing)
            + f" (expected SAM {config.sam_model_type} checkpoint {config.sam_checkpoint}, e.g. from "
            "https://dl.fbaipublicfiles.com/segment_anything/sam_vit_b_01ec64.pth, and open_clip "
            f"{config.clip_model} weights {config.clip_checkpoint}, e.g. from the Hugging Face repo "
            "laion/CLIP-ViT-B-32-laion2B-s34B-b79K; copy both into samclip.weights_dir)")
    return paths


def resolve_device(name: str) -> str:
    import torch

    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return name


def make_mask_generator(sam: Any, config: SamClipConfig) -> MaskGenerator:
    """SAM's automatic mask generator with the configured prompt grid and filters."""
    from segment_anything import SamAutomaticMaskGenerator

    return SamAutomaticMaskGenerator(
        sam, points_per_side=config.points_per_side, points_per_batch=config.points_per_batch,
        pred_iou_thresh=config.pred_iou_thresh, stability_score_thresh=config.stability_score_thresh,
        min_mask_region_area=config.min_mask_region_area, output_mode="binary_mask")


def load_samclip(config: SamClipConfig) -> "SamClipSegmenter":
    """Build the backend from the checkpoints in ``config.weights_dir`` (refuses without them)."""
    sam_path, clip_path = check_weights(config)
    require_packages()
    import open_clip
    from segment_anything import sam_model_registry

    if config.sam_model_type not in sam_model_registry:
        raise SegmenterError(f"samclip.sam_model_type {config.sam_model_type!r} is unknown; "
                             f"known: {', '.join(sam_model_registry)}")
    device = resolve_device(config.device)
    try:
        sam = sam_model_registry[config.sam_model_type](checkpoint=str(sam_path)).to(device)
        clip = open_clip.create_model(config.clip_model, pretrained=str(clip_path), device=device)
    except (RuntimeError, OSError, KeyError, ValueError, EOFError, pickle.UnpicklingError) as exc:
        raise SegmenterError(f"samclip: cannot load the checkpoints in {config.weights_dir}: {exc}") from None
    tokenizer = open_clip.get_tokenizer(config.clip_model)
    return SamClipSegmenter(config, make_mask_generator(sam, config), clip, tokenizer, device=device)


class SamClipSegmenter(Segmenter):
    """SAM + CLIP over models already built (``load_samclip`` builds them from checkpoints;
    tests pass small randomly initialised ones)."""

    name = "samclip"

    def __init__(self, config: SamClipConfig, mask_generator: MaskGenerator, clip_model: Any,
                 tokenizer: Any, device: str = "cpu") -> None:
        import torch

        self.config = config
        self.mask_generator = mask_generator
        self.clip = clip_model.eval()
        self.device = device
        self.classes = VOCABULARY
        size = getattr(self.clip.visual, "image_size", 224)
        self.input_size = tuple(size) if isinstance(size, (tuple, list)) else (int(size), int(size))
        self._mean = torch.tensor(OPENAI_MEAN, device=device).view(1, 3, 1, 1)
        self._std = torch.tensor(OPENAI_STD, device=device).view(1, 3, 1, 1)
        self.text_features = self._embed_classes(tokenizer)

    # -- CLIP --------------------------------------------------------------------------------
    def _embed_classes(self, tokenizer: Any):
        """Class embeddings (C x D, unit norm): the mean of each class's prompt embeddings."""
        import torch

        prompts = [t.format(p) for p in self.config.class_prompts for t in self.config.templates]
        with torch.no_grad():
            tokens = tokenizer(prompts).to(self.device)
            feats = self.clip.encode_text(tokens)
            feats = feats / feats.norm(dim=-1, keepdim=True)
            feats = feats.view(len(self.config.class_prompts), len(self.config.templates), -1).mean(dim=1)
            return feats / feats.norm(dim=-1, keepdim=True)

    def crops(self, rgb: np.ndarray, masks: Sequence[np.ndarray]):
        """CLIP input tensor (M x 3 x H x W) of the masks' boxes, outside-mask pixels greyed."""
        import torch
        import torch.nn.functional as F

        img = torch.from_numpy(np.ascontiguousarray(rgb)).to(self.device).permute(2, 0, 1).float() / 255.0
        h, w = rgb.shape[:2]
        grey = torch.tensor(OPENAI_MEAN, device=self.device).view(3, 1, 1)
        out = []
        for m in masks:
            ys, xs = np.nonzero(m)
            y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
            my, mx = int(self.config.crop_margin * (y1 - y0)), int(self.config.crop_margin * (x1 - x0))
            y0, y1, x0, x1 = max(0, y0 - my), min(h, y1 + my), max(0, x0 - mx), min(w, x1 + mx)
            crop = img[:, y0:y1, x0:x1]
            if self.config.mask_background:
                keep = torch.from_numpy(np.ascontiguousarray(m[y0:y1, x0:x1])).to(self.device)
                crop = torch.where(keep[None], crop, grey)
            side = max(crop.shape[1], crop.shape[2])     # pad to a square so CLIP sees no distortion
            py, px = side - crop.shape[1], side - crop.shape[2]
            crop = F.pad(crop - grey, (px // 2, px - px // 2, py // 2, py - py // 2)) + grey
            out.append(F.interpolate(crop[None], size=self.input_size, mode="bilinear", align_corners=False))
        batch = torch.cat(out, dim=0)
        return (batch - self._mean) / self._std

    def classify(self, rgb: np.ndarray, masks: Sequence[np.ndarray]) -> np.ndarray:
        """Class probabilities (M x 7 float32) of each mask, by CLIP zero-shot."""
        import torch

        if not masks:
            return np.zeros((0, len(self.classes)), np.float32)
        with torch.no_grad():
            feats = self.clip.encode_image(self.crops(rgb, masks))
            feats = feats / feats.norm(dim=-1, keepdim=True)
            logits = self.clip.logit_scale.exp() * feats @ self.text_features.T
            return logits.softmax(dim=-1).float().cpu().numpy()

    # -- the interface ------------------------------------------------------------------------
    def segment(self, rgb: Optional[np.ndarray], depth_m: Optional[np.ndarray],
                intrinsics: CameraIntrinsics) -> SegmentationResult:
        h, w = check_inputs(rgb, depth_m, intrinsics)
        if rgb is None:
            raise SegmenterError("samclip needs an RGB image (the frame carries none)")
        records = self.mask_generator.generate(rgb)
        masks = [np.asarray(r["segmentation"], bool) for r in records]
        masks = [m for m in masks if m.shape == (h, w) and m.any()]
        probs = self.classify(rgb, masks)
        return paint_masks(masks, probs, self.classes, self.config.gate, (h, w))


def paint_masks(masks: Sequence[np.ndarray], probs: np.ndarray, classes: Sequence[str], gate: float,
                shape: tuple[int, int]) -> SegmentationResult:
    """Label image from classified masks: largest first, trunk/leaves only above ``gate``."""
    index = np.full(shape, NO_LABEL, np.uint8)
    conf = np.zeros(shape, np.float32)
    gated = {classes.index(c) for c in GATED if c in classes}
    order = sorted(range(len(masks)), key=lambda i: -int(masks[i].sum()))
    for i in order:
        k = int(np.argmax(probs[i]))
        p = float(probs[i, k])
        if k in gated and not p > gate:
            continue
        index[masks[i]] = k
        conf[masks[i]] = p
    return SegmentationResult(tuple(classes), index, conf)
