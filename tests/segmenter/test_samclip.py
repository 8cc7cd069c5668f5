"""The SAM + CLIP backend's code path with small randomly initialised models (no weights).

Shapes, crops, the class embeddings, the p > gate rule, the mapping of classes to labels, and
the refusal to start without checkpoints. Skipped, saying why, where torch, segment_anything or
open_clip do not import (they are the optional ``samclip`` extra).
"""

import importlib.util

import numpy as np
import pytest

MISSING = [m for m in ("torch", "segment_anything", "open_clip") if importlib.util.find_spec(m) is None]
pytestmark = pytest.mark.skipif(bool(MISSING), reason=f"samclip backend needs {', '.join(MISSING)} "
                                                      "(pip install 'stembot[samclip]')")

from common.messages import Intrinsics  # noqa: E402
from services.semantics.segmenter.base import SegmenterError  # noqa: E402
from services.semantics.segmenter.config import SamClipConfig, SegmenterBackendConfig  # noqa: E402
from services.semantics.segmenter.vocabulary import NO_LABEL, VOCABULARY, to_gt_ids  # noqa: E402

K = Intrinsics(60.0, 60.0, 40.0, 24.0, 80, 48)
TRUNK, LEAVES, WALL = VOCABULARY.index("trunk"), VOCABULARY.index("leaves"), VOCABULARY.index("wall")


@pytest.fixture(scope="module")
def parts():
    import open_clip

    from services.semantics.segmenter.backends.samclip_models import tiny_clip, tiny_sam

    return tiny_sam(seed=0), tiny_clip(seed=0), open_clip.get_tokenizer("ViT-B-32")


def _config(**kw):
    # random weights predict random mask quality: let every mask through the SAM filters
    base = dict(points_per_side=4, pred_iou_thresh=-1e9, stability_score_thresh=-1e9, min_mask_region_area=0)
    base.update(kw)
    return SamClipConfig(**base)


def _segmenter(parts, **kw):
    from services.semantics.segmenter.backends.samclip import SamClipSegmenter, make_mask_generator

    sam, clip, tok = parts
    cfg = _config(**kw)
    return SamClipSegmenter(cfg, make_mask_generator(sam, cfg), clip, tok)


def _image(seed=0):
    rng = np.random.default_rng(seed)
    img = np.full((48, 80, 3), 200, np.uint8)
    img[:, 30:45] = (120, 100, 80)        # a "stem"
    img[5:25, 50:75] = (60, 130, 45)      # a "leaf"
    return np.clip(img + rng.integers(-10, 10, img.shape), 0, 255).astype(np.uint8)


def test_class_embeddings_average_the_templates(parts):
    seg = _segmenter(parts)
    tf = seg.text_features
    assert tuple(tf.shape) == (len(VOCABULARY), 32)
    assert np.allclose(tf.norm(dim=-1).numpy(), 1.0, atol=1e-5)


def test_crops_have_the_clip_input_shape(parts):
    seg = _segmenter(parts)
    masks = [np.zeros((48, 80), bool) for _ in range(3)]
    masks[0][:, 30:45] = True
    masks[1][5:25, 50:75] = True
    masks[2][40:48, 0:3] = True
    batch = seg.crops(_image(), masks)
    assert tuple(batch.shape) == (3, 3, 32, 32)
    probs = seg.classify(_image(), masks)
    assert probs.shape == (3, len(VOCABULARY)) and np.allclose(probs.sum(1), 1.0, atol=1e-5)


def test_full_pipeline_with_random_models_keeps_the_contract(parts):
    seg = _segmenter(parts)
    res = seg.segment(_image(), None, K)
    assert res.classes == VOCABULARY
    assert res.index.shape == (48, 80) and res.index.dtype == np.uint8
    assert res.confidence.dtype == np.float32
    gated = np.isin(res.index, [TRUNK, LEAVES])
    assert (res.confidence[gated] > 0.9).all()          # trunk/leaves only above the gate
    assert (res.confidence[res.index == NO_LABEL] == 0).all()


def test_a_confident_trunk_mask_becomes_traversable(parts, monkeypatch):
    """Rig CLIP so every crop embeds exactly like the text 'trunk': p(trunk) ~ 1 passes the gate.
    (A random text tower embeds all prompts nearly alike, hence the large logit scale.)"""
    seg = _segmenter(parts)
    monkeypatch.setattr(seg.clip, "encode_image", lambda x: seg.text_features[TRUNK].expand(len(x), -1) * 3.0)
    torch = __import__("torch")
    saved = seg.clip.logit_scale.detach().clone()
    with torch.no_grad():
        seg.clip.logit_scale.fill_(np.log(1e6))
    try:
        res = seg.segment(_image(), None, K)
    finally:
        with torch.no_grad():
            seg.clip.logit_scale.copy_(saved)
    assert seg.mask_generator.generate(_image()), "the random SAM proposed no mask"
    painted = res.index != NO_LABEL
    assert painted.any()
    assert (res.index[painted] == TRUNK).all() and (res.confidence[painted] > 0.9).all()
    gt = to_gt_ids(res.classes, res.index)
    assert set(np.unique(gt[painted])) == {1}


def test_gate_and_painting_order():
    from services.semantics.segmenter.backends.samclip import paint_masks

    big = np.zeros((10, 10), bool)
    big[:, :] = True
    small = np.zeros((10, 10), bool)
    small[2:5, 2:5] = True
    weak = np.zeros((10, 10), bool)
    weak[7:9, 7:9] = True
    p = np.zeros((3, len(VOCABULARY)), np.float32)
    p[0, LEAVES] = 0.95                       # big: leaves, passes the gate
    p[1, TRUNK] = 0.97                        # small: trunk, passes, painted over the big mask
    p[2, TRUNK] = 0.85                        # weak: trunk below the gate, not painted
    p[:, WALL] = 1 - p.max(1)
    res = paint_masks([big, small, weak], p, VOCABULARY, 0.90, (10, 10))
    assert (res.index[small] == TRUNK).all() and np.allclose(res.confidence[small], 0.97)
    assert (res.index[weak] == LEAVES).all()  # keeps the big mask's class
    assert res.index[0, 9] == LEAVES


def test_background_classes_are_painted_whatever_their_probability():
    from services.semantics.segmenter.backends.samclip import paint_masks

    m = np.ones((4, 4), bool)
    p = np.full((1, len(VOCABULARY)), 0.05, np.float32)
    p[0, WALL] = 0.7
    res = paint_masks([m], p, VOCABULARY, 0.90, (4, 4))
    assert (res.index == WALL).all() and np.allclose(res.confidence, 0.7)
    assert (to_gt_ids(res.classes, res.index) == 3).all()


def test_without_rgb_it_refuses_the_frame(parts):
    seg = _segmenter(parts)
    with pytest.raises(SegmenterError, match="needs an RGB image"):
        seg.segment(None, np.zeros((48, 80), np.float32), K)


def test_refuses_to_start_without_weights_naming_the_files(tmp_path):
    from services.semantics.segmenter.registry import make_segmenter

    with pytest.raises(SegmenterError, match="weights_dir"):
        make_segmenter(SegmenterBackendConfig(backend="samclip"))
    cfg = SegmenterBackendConfig(backend="samclip", samclip=SamClipConfig(weights_dir=str(tmp_path)))
    with pytest.raises(SegmenterError) as err:
        make_segmenter(cfg)
    assert "sam_vit_b_01ec64.pth" in str(err.value) and "open_clip_pytorch_model.bin" in str(err.value)
    (tmp_path / "sam_vit_b_01ec64.pth").write_bytes(b"")
    with pytest.raises(SegmenterError) as err:
        make_segmenter(cfg)
    assert "open_clip_pytorch_model.bin" in str(err.value) and "missing " + str(tmp_path / "sam") not in str(err.value)


def test_corrupt_checkpoints_are_a_clear_error(tmp_path):
    from services.semantics.segmenter.registry import make_segmenter

    (tmp_path / "sam_vit_b_01ec64.pth").write_bytes(b"not a checkpoint")
    (tmp_path / "open_clip_pytorch_model.bin").write_bytes(b"not a checkpoint")
    cfg = SegmenterBackendConfig(backend="samclip", samclip=SamClipConfig(weights_dir=str(tmp_path), device="cpu"))
    with pytest.raises(SegmenterError, match="cannot load the checkpoints"):
        make_segmenter(cfg)


def test_checkpoints_saved_from_random_models_load(tmp_path, parts):
    """The loading path end to end: a state dict saved by torch loads into the named architecture."""
    import torch

    from services.semantics.segmenter.backends import samclip

    sam, clip, _ = parts
    torch.save(sam.state_dict(), tmp_path / "sam_tiny.pth")
    torch.save(clip.state_dict(), tmp_path / "clip_tiny.bin")
    cfg = _config(weights_dir=str(tmp_path), sam_checkpoint="sam_tiny.pth", clip_checkpoint="clip_tiny.bin",
                  device="cpu")
    paths = samclip.check_weights(cfg)
    assert [p.name for p in paths] == ["sam_tiny.pth", "clip_tiny.bin"]
    state = torch.load(paths[0], weights_only=True)
    assert set(state) == set(sam.state_dict())
