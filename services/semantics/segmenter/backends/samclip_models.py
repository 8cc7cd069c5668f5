"""Builders for SAM and CLIP of any size, with random weights.

``segment_anything``'s registry only builds the three published sizes at 1024 px; the same
modules build a SAM of any width, depth and input size. Small random models exercise the whole
SAM + CLIP code path (shapes, crops, the gate, the label mapping) on a CPU in a second, with no
checkpoint; ``load_samclip`` uses the published sizes with their checkpoints.
"""

from __future__ import annotations

from functools import partial
from typing import Any, Sequence


def build_sam(embed_dim: int = 768, depth: int = 12, num_heads: int = 12,
              global_attn_indexes: Sequence[int] = (2, 5, 8, 11), image_size: int = 1024,
              patch_size: int = 16, prompt_embed_dim: int = 256, window_size: int = 14,
              decoder_mlp_dim: int = 2048, decoder_heads: int = 8, seed: int | None = None) -> Any:
    """A ``segment_anything.modeling.Sam`` (defaults: the vit_b layout), randomly initialised."""
    import torch
    from segment_anything.modeling import ImageEncoderViT, MaskDecoder, PromptEncoder, Sam, TwoWayTransformer

    if seed is not None:
        torch.manual_seed(seed)
    grid = image_size // patch_size
    sam = Sam(
        image_encoder=ImageEncoderViT(
            depth=depth, embed_dim=embed_dim, img_size=image_size, mlp_ratio=4,
            norm_layer=partial(torch.nn.LayerNorm, eps=1e-6), num_heads=num_heads, patch_size=patch_size,
            qkv_bias=True, use_rel_pos=True, global_attn_indexes=tuple(global_attn_indexes),
            window_size=window_size, out_chans=prompt_embed_dim),
        prompt_encoder=PromptEncoder(
            embed_dim=prompt_embed_dim, image_embedding_size=(grid, grid),
            input_image_size=(image_size, image_size), mask_in_chans=16),
        mask_decoder=MaskDecoder(
            num_multimask_outputs=3,
            transformer=TwoWayTransformer(depth=2, embedding_dim=prompt_embed_dim, mlp_dim=decoder_mlp_dim,
                                          num_heads=decoder_heads),
            transformer_dim=prompt_embed_dim, iou_head_depth=3, iou_head_hidden_dim=prompt_embed_dim),
        pixel_mean=[123.675, 116.28, 103.53],
        pixel_std=[58.395, 57.12, 57.375],
    )
    return sam.eval()


def tiny_sam(seed: int = 0) -> Any:
    """A ~0.3 M-parameter SAM on 64 px inputs (4x4 patch grid of 16 px): for tests."""
    return build_sam(embed_dim=32, depth=2, num_heads=2, global_attn_indexes=(1,), image_size=64,
                     prompt_embed_dim=32, window_size=2, decoder_mlp_dim=64, decoder_heads=2, seed=seed)


def build_clip(embed_dim: int = 512, image_size: int = 224, vision_layers: int = 12, vision_width: int = 768,
               patch_size: int = 32, text_layers: int = 12, text_width: int = 512, text_heads: int = 8,
               seed: int | None = None) -> Any:
    """An ``open_clip.CLIP`` (defaults: the ViT-B-32 layout), randomly initialised; it takes the
    tokens of ``open_clip.get_tokenizer('ViT-B-32')`` (77-token context, 49408-word vocabulary)."""
    import open_clip
    import torch
    from open_clip.model import CLIPTextCfg, CLIPVisionCfg

    if seed is not None:
        torch.manual_seed(seed)
    model = open_clip.CLIP(
        embed_dim=embed_dim,
        vision_cfg=CLIPVisionCfg(layers=vision_layers, width=vision_width, patch_size=patch_size,
                                 image_size=image_size, head_width=min(64, vision_width)),
        text_cfg=CLIPTextCfg(context_length=77, vocab_size=49408, width=text_width, heads=text_heads,
                             layers=text_layers),
    )
    return model.eval()


def tiny_clip(seed: int = 0) -> Any:
    """A small CLIP on 32 px crops: for tests."""
    return build_clip(embed_dim=32, image_size=32, vision_layers=1, vision_width=32, patch_size=8,
                      text_layers=1, text_width=32, text_heads=2, seed=seed)
