"""The encoder, MAE and STP checked against their definitions (MAE / STP papers, timm, released layout)."""

import math

import pytest
import timm
import torch

from stp.models import create_model
from stp.models.mae import insert_mask_tokens, reconstruction_loss
from stp.models.vit import VisionTransformer, patchify, random_masking, sincos_2d, unpatchify


def test_random_masking_counts_and_inverse_permutation():
    torch.manual_seed(0)
    x = torch.arange(2 * 49 * 4, dtype=torch.float32).reshape(2, 49, 4)
    for ratio, expected_keep in [(0.75, 12), (0.95, 2), (0.5, 24), (0.9, 4)]:
        kept, mask, ids_restore = random_masking(x, ratio)
        assert kept.shape == (2, expected_keep, 4) == (2, int(49 * (1 - ratio)), 4)
        assert mask.sum(dim=1).tolist() == [49 - expected_keep] * 2
        # The kept tokens are exactly the tokens where mask == 0, and ids_restore inverts the shuffle.
        for b in range(2):
            kept_rows = set(kept[b, :, 0].long().tolist())
            unmasked_rows = set(x[b, mask[b] == 0, 0].long().tolist())
            assert kept_rows == unmasked_rows
        token = torch.zeros(1, 1, 4) - 1
        restored = insert_mask_tokens(torch.cat([x[:, :1], kept], dim=1), ids_restore, token)[:, 1:]
        visible = mask == 0
        assert torch.equal(restored[visible], x[visible])
        assert torch.all(restored[~visible] == -1)


def test_sincos_matches_mae_definition():
    emb = sincos_2d(8, (2, 3))
    assert emb.shape == (7, 8)
    assert (emb[0] == 0).all()  # CLS row zeros
    # Patch (row 1, col 2) is index 1 + 1*3 + 2; MAE: first half encodes grid[0] = column index.
    row, col = 1, 2
    omega = 1.0 / 10000 ** (torch.arange(2, dtype=torch.float64) / 2.0)
    expected_first = torch.cat([torch.sin(col * omega), torch.cos(col * omega)])
    expected_second = torch.cat([torch.sin(row * omega), torch.cos(row * omega)])
    got = torch.from_numpy(emb[1 + row * 3 + col]).double()
    assert torch.allclose(got[:4], expected_first, atol=1e-6)
    assert torch.allclose(got[4:], expected_second, atol=1e-6)


def test_patchify_roundtrip_non_square():
    images = torch.randn(2, 3, 32, 48)
    patches = patchify(images, 16)
    assert patches.shape == (2, 6, 16 * 16 * 3)
    assert torch.equal(unpatchify(patches, 16, (2, 3)), images)


def test_norm_pix_target_and_loss_only_over_removed_patches():
    torch.manual_seed(0)
    images = torch.randn(2, 3, 32, 32)
    target = patchify(images, 16)
    mean, var = target.mean(-1, keepdim=True), target.var(-1, keepdim=True)
    normed = (target - mean) / (var + 1e-6) ** 0.5
    mask = torch.tensor([[1.0, 0.0, 0.0, 1.0], [0.0, 1.0, 0.0, 0.0]])
    pred = torch.randn_like(target)
    expected = (((pred - normed) ** 2).mean(-1) * mask).sum() / 3
    assert torch.allclose(reconstruction_loss(images, pred, mask, 16, True), expected)
    # Changing predictions of visible patches does not change the loss; removed ones do.
    pred2 = pred.clone()
    pred2[mask == 0] += 100.0
    assert torch.allclose(reconstruction_loss(images, pred2, mask, 16, True), expected)
    pred2[0, 0] += 1.0
    assert not torch.allclose(reconstruction_loss(images, pred2, mask, 16, True), expected)
    # Perfect norm-pix prediction gives zero; without norm-pix the raw target is used.
    assert reconstruction_loss(images, normed, torch.ones(2, 4), 16, True) < 1e-10
    assert reconstruction_loss(images, target, torch.ones(2, 4), 16, False) == 0


@pytest.mark.parametrize("size,patch", [(32, 16), (48, 8)])
def test_cls_feature_equals_timm(size, patch):
    torch.manual_seed(0)
    ours = create_model(f"vit_tiny_patch{patch}", img_size=size, depth=2).eval()
    ref = timm.models.vision_transformer.VisionTransformer(
        img_size=size, patch_size=patch, embed_dim=192, depth=2, num_heads=3, num_classes=0,
        global_pool="token", class_token=True,
    ).eval()
    missing, unexpected = ref.load_state_dict(ours.state_dict(), strict=True)
    assert not missing and not unexpected
    x = torch.randn(3, 3, size, size)
    with torch.no_grad():
        assert torch.allclose(ours(x), ref(x), atol=1e-5)
        ours.set_fused_attention(False)
        assert torch.allclose(ours(x), ref(x), atol=1e-5)


def test_wrong_image_size_is_a_clear_error():
    model = create_model("vit_tiny_patch16", img_size=32, depth=1)
    with pytest.raises(ValueError, match="expected images of size 32x32, got 48x48"):
        model(torch.randn(1, 3, 48, 48))
    with pytest.raises(ValueError, match="not divisible by the patch size"):
        create_model("vit_tiny_patch16", img_size=40)
    with pytest.raises(ValueError, match="unknown model name"):
        create_model("resnet50")
    with pytest.raises(ValueError, match="unknown argument"):
        create_model("mae_vit_tiny_patch16", temporal_decoder="self_cross")


def test_stp_base_state_dict_matches_released_layout():
    """The released STP ViT-B/16 checkpoint: 434 tensors with these names and shapes."""
    state = create_model("stp_vit_base_patch16").state_dict()
    assert len(state) == 434
    D, d, L, P = 768, 512, 196, 16 * 16 * 3
    expected = {
        "cls_token": (1, 1, D), "pos_embed": (1, 1 + L, D), "patch_embed.proj.weight": (D, 3, 16, 16),
        "blocks.11.attn.qkv.weight": (3 * D, D), "blocks.11.mlp.fc1.weight": (4 * D, D), "norm.weight": (D,),
        "decoder_embed_1.weight": (d, D), "decoder_embed_2.weight": (d, D), "mask_token": (1, 1, d),
        "decoder_pos_embed": (1, 1 + L, d), "decoder_blocks_1.7.attn.qkv.weight": (3 * d, d),
        "decoder_blocks_2.7.self_attn.qkv.weight": (3 * d, d), "decoder_blocks_2.7.self_attn.proj.bias": (d,),
        "decoder_blocks_2.0.query_norm.weight": (d,), "decoder_blocks_2.0.context_norm.bias": (d,),
        "decoder_blocks_2.0.cross_attn.q.weight": (d, d), "decoder_blocks_2.0.cross_attn.kv.weight": (2 * d, d),
        "decoder_blocks_2.0.cross_attn.proj.weight": (d, d), "decoder_blocks_2.0.norm2.weight": (d,),
        "decoder_blocks_2.0.mlp.fc2.weight": (d, 4 * d), "decoder_norm.weight": (d,),
        "decoder_pred_1.weight": (P, d), "decoder_pred_2.bias": (P,),
    }
    for name, shape in expected.items():
        assert tuple(state[name].shape) == shape, name
    assert sum(k.startswith(("cls_token", "pos_embed", "patch_embed", "blocks.", "norm.")) for k in state) == 150
    assert sum(k.startswith("decoder_blocks_2.0.") for k in state) == 22
    assert not any(k.startswith("decoder_blocks_2.8.") for k in state)


def test_mae_base_matches_facebookresearch_layout():
    state = create_model("mae_vit_base_patch16").state_dict()
    assert len(state) == 254
    for name in ["decoder_embed.weight", "mask_token", "decoder_pos_embed", "decoder_blocks.7.mlp.fc2.bias",
                 "decoder_norm.weight", "decoder_pred.weight"]:
        assert name in state
    assert tuple(state["decoder_pred.weight"].shape) == (768, 512)


def test_stp_temporal_loss_reaches_encoder_through_fixed_context():
    torch.manual_seed(0)
    model = create_model("stp_vit_tiny_patch16", img_size=32, depth=2, decoder_depth=3, spatial_prediction=True)
    seen = []

    def record(module, args):
        seen.append(args[1])

    handles = [block.register_forward_pre_hook(record) for block in model.decoder_blocks_2]
    frames = torch.randn(2, 2, 3, 32, 32)
    out = model.predict(frames[:, 0], frames[:, 1])
    for handle in handles:
        handle.remove()
    # The same context tensor (Z_c) goes into every temporal block, and it is part of the graph.
    assert len(seen) == 3 and all(ctx is seen[0] for ctx in seen)
    assert seen[0].requires_grad and seen[0].shape[1] == 1 + int(4 * 0.25)
    model.zero_grad()
    out["loss_temporal"].backward()
    assert model.blocks[0].attn.qkv.weight.grad.abs().sum() > 0
    assert model.decoder_blocks_2[0].cross_attn.kv.weight.grad.abs().sum() > 0
    # The spatial decoder gets no gradient from the temporal loss.
    assert model.decoder_blocks_1[0].attn.qkv.weight.grad is None


def test_stp_loss_weights_and_ablations():
    torch.manual_seed(0)
    frames = torch.randn(2, 2, 3, 32, 32)
    model = create_model("stp_vit_tiny_patch16", img_size=32, depth=1, decoder_depth=1,
                         spatial_loss_weight=0.5, temporal_loss_weight=2.0)
    torch.manual_seed(1)
    out = model.predict(frames[:, 0], frames[:, 1])
    assert torch.allclose(out["loss"], 0.5 * out["loss_spatial"] + 2.0 * out["loss_temporal"])
    # L = 4: keep int(4 * 0.25) = 1 of the current frame and int(4 * 0.05) = 0 of the future frame.
    assert out["mask_current"].sum(1).tolist() == [3, 3] and out["mask_future"].sum(1).tolist() == [4, 4]

    no_spatial = create_model("stp_vit_tiny_patch16", img_size=32, depth=1, current_mask_ratio=0.0,
                              spatial_prediction=False, future_mask_ratio=0.9)
    assert not hasattr(no_spatial, "decoder_blocks_1")
    out = no_spatial.predict(frames[:, 0], frames[:, 1])
    assert "loss_spatial" not in out and out["mask_current"].sum() == 0
    joint = create_model("stp_vit_tiny_patch16", img_size=32, depth=1, temporal_decoder="joint_self",
                         temporal_decoder_depth=3)
    assert len(joint.decoder_blocks_2) == 3 and "decoder_blocks_2.0.attn.qkv.weight" in joint.state_dict()
    assert math.isfinite(joint({"frames": frames})["loss"].item())
    with pytest.raises(ValueError, match="spatial_prediction needs"):
        create_model("stp_vit_tiny_patch16", img_size=32, current_mask_ratio=0.0)


def test_attention_capture_is_opt_in_and_rows_sum_to_one():
    torch.manual_seed(0)
    model = create_model("vit_tiny_patch16", img_size=32, depth=2).eval()
    x = torch.randn(2, 3, 32, 32)
    with torch.no_grad():
        reference = model(x)
        assert all(block.attn.attention_weights is None for block in model.blocks)
        model.set_attention_capture(True, layers=[1])
        captured = model(x)
    assert torch.allclose(reference, captured, atol=1e-5)
    weights = model.blocks[1].attn.attention_weights
    assert model.blocks[0].attn.attention_weights is None
    assert weights.shape == (2, 3, 5, 5)
    assert torch.allclose(weights.sum(-1), torch.ones(2, 3, 5))
    model.set_attention_capture(False)
    assert model.blocks[1].attn.attention_weights is None


def test_mae_and_stp_losses_fall_on_a_fixed_batch():
    torch.manual_seed(0)
    frames = torch.randn(4, 2, 3, 32, 32)
    for name in ["mae_vit_tiny_patch16", "stp_vit_tiny_patch16"]:
        model = create_model(name, img_size=32, depth=2, decoder_depth=1)
        optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
        losses = []
        for _ in range(30):
            torch.manual_seed(0)  # the same masks every step: the loss must fall
            loss = model({"frames": frames})["loss"]
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            losses.append(loss.item())
        assert losses[-1] < 0.7 * losses[0], (name, losses[0], losses[-1])


def test_vit_forward_encoder_without_mask_keeps_order():
    model = VisionTransformer(img_size=32, patch_size=16, embed_dim=32, depth=1, num_heads=2)
    tokens, mask, ids = model.forward_encoder(torch.randn(2, 3, 32, 32), 0.0)
    assert tokens.shape == (2, 5, 32) and mask.sum() == 0 and ids[0].tolist() == [0, 1, 2, 3]


@pytest.mark.parametrize("kwargs", [{}, {"temporal_decoder": "joint_self"},
                                    {"current_mask_ratio": 0.0, "spatial_prediction": False, "future_mask_ratio": 0.9}])
def test_stp_pair_encoder_gives_the_two_pass_loss_and_gradients(kwargs):
    """Both frames in one encoder pass (block-diagonal attention) = the released code's two passes:
    same tokens, masks, loss and gradients for the same weights and masks."""
    torch.manual_seed(0)
    model = create_model("stp_vit_tiny_patch16", img_size=48, depth=2, decoder_depth=2, **kwargs)
    frames = torch.randn(3, 2, 3, 48, 48)
    noise = torch.rand(3, 2, model.num_patches)
    pair = model.forward_pair_encoder(frames[:, 0], frames[:, 1], noise[:, 0], noise[:, 1])
    two = (model.forward_encoder(frames[:, 0], model.current_mask_ratio, noise[:, 0]),
           model.forward_encoder(frames[:, 1], model.future_mask_ratio, noise[:, 1]))
    for (tokens, mask, ids), (ref_tokens, ref_mask, ref_ids) in zip(pair, two):
        torch.testing.assert_close(tokens, ref_tokens, atol=1e-5, rtol=1e-5)
        assert torch.equal(mask, ref_mask) and torch.equal(ids, ref_ids)
    losses, grads = {}, {}
    for fused in (True, False):
        model.set_fused_attention(fused)
        for reference in (True, False):
            model.zero_grad()
            model.pair_encoding = not reference
            out = model({"frames": frames, "mask_noise": noise})
            out["loss"].backward()
            losses[fused, reference] = {k: v.item() for k, v in out.items()}
            grads[fused, reference] = {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}
    expected, expected_grads = losses[False, True], grads[False, True]  # the reference: explicit, two passes
    for key in losses:
        assert losses[key] == pytest.approx(expected, rel=1e-5), key
        assert grads[key].keys() == expected_grads.keys()
        for name, grad in grads[key].items():
            torch.testing.assert_close(grad, expected_grads[name], atol=1e-5, rtol=1e-4, msg=f"{key} {name}")


def test_set_fused_attention_reaches_the_cross_attention():
    model = create_model("stp_vit_tiny_patch16", img_size=32, depth=1, decoder_depth=1)
    model.set_fused_attention(False)
    assert model.decoder_blocks_2[0].cross_attn.fused is False and model.blocks[0].attn.fused is False


def test_attention_paths_agree_with_a_bias_and_in_cpu_bf16_training():
    from stp.models.vit import attention

    torch.manual_seed(0)
    q, k, v = (torch.randn(2, 3, 7, 16, requires_grad=True) for _ in range(3))
    bias = torch.zeros(7, 7).masked_fill_(torch.rand(7, 7) < 0.3, float("-inf")).fill_diagonal_(0.0)
    torch.testing.assert_close(attention(q, k, v, bias, fused=True), attention(q, k, v, bias, fused=False))
    # CPU bf16 with gradients takes the explicit product (fast backward); inference keeps SDPA. Same values.
    with torch.autocast("cpu", dtype=torch.bfloat16):
        qb, kb, vb = (t.to(torch.bfloat16) for t in (q, k, v))
        out = attention(qb, kb, vb, bias, fused=True)
        with torch.no_grad():
            sdpa = attention(qb, kb, vb, bias, fused=True)
    torch.testing.assert_close(out.float(), sdpa.float(), atol=2e-2, rtol=2e-2)
    torch.testing.assert_close(out.float(), attention(q, k, v, bias).detach(), atol=3e-2, rtol=3e-2)
