"""MaskViT: windows, masking objective, decoding, tokenizer, encoder view, and a tiny overfit run."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from maskvit.decode import SCHEDULES, gamma, iterative_decode, top_p_filter
from maskvit.model import (
    MaskViT,
    MaskViTConfig,
    WindowLayer,
    is_maskvit_checkpoint,
    save_maskvit,
    window_partition,
    window_reverse,
)
from maskvit.tokenizer import FrameDataset, TokenizerConfig, TokenizerTraining, VQTokenizer, tokenize_clips
from stp import load_encoder
from stp.config import ConfigError


def tiny_cfg(**kw) -> MaskViTConfig:
    base = dict(
        codebook_size=32, frames=4, grid=8, embed_dim=32, depth=1, num_heads=2,
        spatial_window=(1, 8, 8), spatiotemporal_window=(4, 4, 4),
    )
    base.update(kw)
    return MaskViTConfig(**base)


# ------------------------------------------------------------------ windows
@pytest.mark.parametrize("window", [(1, 8, 8), (4, 4, 4), (2, 4, 2)])
def test_window_layer_is_local(window):
    torch.manual_seed(0)
    layer = WindowLayer(16, 2, 2.0, window).eval()
    x = torch.randn(1, 4, 8, 8, 16)
    query = (1, 5, 6)  # (t, y, x) of the token whose output we watch
    start = [q // w * w for q, w in zip(query, window)]
    inside = tuple(s + (q - s + 1) % w for q, s, w in zip(query, start, window))  # another token in the window
    outside = tuple((s + w) % n for s, w, n in zip(start, window, (4, 8, 8)))  # the next window over
    assert inside != query
    with torch.no_grad():
        ref = layer(x)[0, query[0], query[1], query[2]]
        x_out = x.clone()
        x_out[0, outside[0], outside[1], outside[2]] += 5 * torch.randn(16)
        same = layer(x_out)[0, query[0], query[1], query[2]]
        x_in = x.clone()
        x_in[0, inside[0], inside[1], inside[2]] += 5 * torch.randn(16)
        changed = layer(x_in)[0, query[0], query[1], query[2]]
    assert torch.allclose(ref, same, atol=1e-6)
    assert not torch.allclose(ref, changed, atol=1e-3)


@pytest.mark.parametrize("window", [(1, 8, 8), (4, 4, 4), (2, 2, 4)])
def test_windows_tile_the_video_exactly(window):
    T, H, W = 4, 8, 8
    ids = torch.arange(T * H * W, dtype=torch.float32).reshape(1, T, H, W, 1)
    windows = window_partition(ids, window)  # (nW, wt*wh*ww, 1)
    assert windows.shape == (T * H * W // math.prod(window), math.prod(window), 1)
    assert sorted(windows.flatten().long().tolist()) == list(range(T * H * W))  # every token exactly once
    for win in windows[..., 0].long():
        t, y, x = np.unravel_index(win.numpy(), (T, H, W))
        # each window is one axis-aligned box of the window's shape
        assert (t.max() - t.min() + 1, y.max() - y.min() + 1, x.max() - x.min() + 1) == window
        assert t.min() % window[0] == 0 and y.min() % window[1] == 0 and x.min() % window[2] == 0
    assert torch.equal(window_reverse(windows, window, (1, T, H, W)), ids)


def test_spatial_window_is_a_whole_frame_and_full_attention_mixes_everything():
    cfg = tiny_cfg(depth=1)
    model = MaskViT(cfg).eval()
    spatial = model.blocks[0].spatial
    with torch.no_grad():  # larger weights than the 0.02 init, so any mixing is visible
        for p in spatial.parameters():
            p.normal_(0, 0.3)
    x = torch.randn(1, 4, 8, 8, cfg.embed_dim)
    with torch.no_grad():
        ref = spatial(x)[0, 2, 0, 0]
        y = x.clone()
        y[0, 2, 7, 7] += 3 * torch.randn(cfg.embed_dim)  # same frame, opposite corner: inside the 1 x 8 x 8 window
        assert not torch.allclose(spatial(y)[0, 2, 0, 0], ref, atol=1e-3)
        y = x.clone()
        y[0, 1, 0, 0] += 3 * torch.randn(cfg.embed_dim)  # other frame: outside
        assert torch.allclose(spatial(y)[0, 2, 0, 0], ref, atol=1e-6)
    full = MaskViT(tiny_cfg(attention="full")).blocks[0].spatial
    assert full.window == (4, 8, 8)


def test_bad_window_is_a_clear_error():
    with pytest.raises(ValueError, match="spatiotemporal_window"):
        MaskViT(tiny_cfg(spatiotemporal_window=(4, 3, 3)))


# ------------------------------------------------------------------ masking objective
@pytest.mark.parametrize("goal", [False, True])
def test_masking_ratios_and_context_frames(goal):
    torch.manual_seed(0)
    model = MaskViT(tiny_cfg(context_frames=1, goal_conditioned=goal))
    tokens = torch.randint(0, 32, (512, 4, 8, 8))
    mask, r = model.random_mask(tokens)
    assert r.min() >= 0.5 and r.max() < 1.0
    assert r.max() - r.min() > 0.4  # actually spread over the range
    mask = mask.reshape(512, 4, 64)
    context = [0, 3] if goal else [0]
    assert not mask[:, context].any()
    n_future = (4 - len(context)) * 64
    assert torch.equal(mask.sum((1, 2)), torch.floor(r * n_future).long())


def test_loss_ignores_unmasked_positions():
    torch.manual_seed(0)
    model = MaskViT(tiny_cfg())
    logits = torch.randn(2, 256, 32, requires_grad=True)
    targets = torch.randint(0, 32, (2, 256))
    mask = torch.rand(2, 256) < 0.6
    loss = model.loss(logits, targets, mask)
    loss.backward()
    assert torch.all(logits.grad[~mask] == 0)
    assert torch.all(logits.grad[mask].abs().sum(-1) > 0)
    # equal to the mean CE over masked positions, whatever the logits elsewhere
    ce = torch.nn.functional.cross_entropy(logits[mask], targets[mask])
    assert torch.allclose(loss, ce)
    other = logits.detach().clone()
    other[~mask] = torch.randn_like(other[~mask]) * 10
    assert torch.allclose(model.loss(other, targets, mask), loss.detach())


def test_forward_trains_only_on_masked_future_tokens():
    torch.manual_seed(0)
    model = MaskViT(tiny_cfg(action_dim=3))
    batch = {"tokens": torch.randint(0, 32, (3, 4, 8, 8)), "actions": torch.randn(3, 4, 3)}
    out = model(batch)
    assert out["loss"].ndim == 0 and torch.isfinite(out["loss"])
    assert 0.5 <= out["mask_ratio"] < 1.0
    out["loss"].backward()
    assert model.action_embed.weight.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="action"):
        model({"tokens": batch["tokens"]})


# ------------------------------------------------------------------ decoding
def test_schedules_are_decreasing_from_one_to_zero():
    r = np.linspace(0, 1, 21)
    for name in SCHEDULES:
        values = [gamma(name, float(x)) for x in r]
        assert values[0] == pytest.approx(1.0) and values[-1] == pytest.approx(0.0)
        assert all(a >= b - 1e-12 for a, b in zip(values, values[1:])), name
    for name in ("cosine", "square", "cubic", "exponential"):  # concave: above linear
        assert gamma(name, 0.5) > 0.5
    assert gamma("square_root", 0.5) < 0.5
    with pytest.raises(ValueError, match="schedule"):
        gamma("nope", 0.5)


class Recorder:
    """Runs the real model and keeps every input it was called with."""

    def __init__(self, model, shape):
        self.model, self.shape, self.calls = model, shape, []

    def __call__(self, flat):
        self.calls.append(flat.clone())
        B, T, H, W = self.shape
        return self.model.logits(flat.reshape(self.shape)).reshape(B, T * H * W, -1)


@pytest.mark.parametrize("schedule,top_p", [(name, 1.0) for name in sorted(SCHEDULES)] + [("cosine", 0.9)])
def test_iterative_decoding_follows_the_schedule(schedule, top_p):
    torch.manual_seed(0)
    model = MaskViT(tiny_cfg()).eval()
    B, T, H, W = 2, 4, 8, 8
    tokens = torch.randint(0, 32, (B, T, H, W))
    start = model._masked_video(tokens).reshape(B, -1)
    n0 = int((start[0] == model.mask_id).sum())
    steps = 7
    rec = Recorder(model, (B, T, H, W))
    gen = torch.Generator().manual_seed(1)
    out, info = iterative_decode(rec, start, model.mask_id, steps, schedule, temperature=4.5, top_p=top_p, generator=gen)
    # all N tokens fixed after T steps; no [MASK] left; context untouched
    assert info["forward_passes"] == steps == len(rec.calls)
    assert not (out == model.mask_id).any() and out.max() < 32
    assert torch.equal(out.reshape(B, T, H, W)[:, 0], tokens[:, 0])
    # the number still masked after each step follows floor(n0 * gamma((t+1)/T)), at least one fixed per step
    expected, prev = [], n0
    for t in range(steps):
        prev = min(math.floor(n0 * gamma(schedule, (t + 1) / steps, n0)), prev - 1)
        expected.append(max(prev, 0))
    assert [int(u[0]) for u in info["unknown_per_step"]] == expected
    # tokens fixed at any step are never changed afterwards
    states = rec.calls + [out]
    for before, after in zip(states, states[1:]):
        fixed = before != model.mask_id
        assert torch.equal(after[fixed], before[fixed])


def test_gumbel_free_decoding_keeps_the_most_confident_tokens():
    # temperature 0 = pure log-probability confidence: with one-hot-ish logits the confident half is kept
    K, N = 8, 16
    logits = torch.full((1, N, K), -10.0)
    logits[0, :, 0] = torch.linspace(-5, 10, N)  # token 0 with rising confidence along the sequence
    start = torch.full((1, N), K)
    calls = []

    def logits_fn(flat):
        calls.append(flat.clone())
        return logits

    gen = torch.Generator().manual_seed(0)
    iterative_decode(logits_fn, start, K, steps=2, schedule="linear", temperature=0.0, generator=gen)
    after_first = calls[1][0]
    fixed = (after_first != K).nonzero().flatten().tolist()
    assert fixed == list(range(N // 2, N))  # the N/2 most probable positions


def test_top_p_keeps_the_nucleus():
    logits = torch.log(torch.tensor([[0.5, 0.3, 0.15, 0.05]]))
    kept = torch.isfinite(top_p_filter(logits, 0.7))
    assert kept.tolist() == [[True, True, False, False]]


def test_autoregressive_baseline_uses_one_pass_per_token():
    torch.manual_seed(0)
    model = MaskViT(tiny_cfg(frames=2, grid=4, spatial_window=(1, 4, 4), spatiotemporal_window=(2, 2, 2))).eval()
    tokens = torch.randint(0, 32, (1, 2, 4, 4))
    passes = []
    handle = model.head.register_forward_hook(lambda *a: passes.append(1))
    out, info = model.predict(tokens, method="autoregressive")
    handle.remove()
    assert len(passes) == info["forward_passes"] == 16  # one frame of 4 x 4 unknown tokens
    assert not (out == model.mask_id).any()
    assert torch.equal(out[:, 0], tokens[:, 0])


# ------------------------------------------------------------------ tokenizer and encoder
def test_tokenizer_codes_usage_and_cache(tmp_path):
    torch.manual_seed(0)
    tok = VQTokenizer(TokenizerConfig(image_size=64, channels=(8, 16, 16), latent_dim=16, codebook_size=64, codebook_dim=8))
    frames = torch.rand(6, 3, 64, 64) * 2 - 1
    with pytest.raises(RuntimeError, match="not initialised"):
        tok.encode(frames)
    tok({"frames": frames})  # the first training-mode batch runs the k-means initialisation
    codes = tok.encode(frames)
    assert codes.shape == (6, 16, 16) and codes.dtype == torch.long  # 16 x 16 codes per 64 px frame
    assert tok.decode(codes).shape == (6, 3, 64, 64)
    tok.train()
    training = TokenizerTraining(tok, usage_window=2)
    out = training({"frames": frames.reshape(2, 3, 3, 64, 64)})
    out["loss"].backward()
    assert all(v.ndim == 0 for v in out.values())  # scalars only: what stp.train.train logs
    assert training.window_counts.sum() == 6 * 256 and 0 < out["code_usage"] <= 1 and 1 <= out["perplexity"] <= 64
    training.set_step(1)
    training({"frames": frames[:1]})
    training.set_step(2)  # slot 0 (step 0's codes) is dropped: the window holds steps 1 and 2
    training({"frames": frames[:1]})
    assert training.window_counts.sum() == 2 * 256
    clips = frames.reshape(2, 3, 3, 64, 64)
    first = tokenize_clips(tok.eval(), clips, cache_dir=tmp_path)
    files = list(tmp_path.glob("tokens-*.pt"))
    assert len(files) == 1 and first.shape == (2, 3, 16, 16)
    assert torch.equal(tokenize_clips(tok, clips, cache_dir=tmp_path), first)
    with torch.no_grad():
        tok.decoder.net[0].weight.add_(1.0)  # a different tokenizer -> a different cache key
    tokenize_clips(tok, clips, cache_dir=tmp_path)
    assert len(list(tmp_path.glob("tokens-*.pt"))) == 2


def gan_training(disc_start_step: int, usage_window: int = 1) -> TokenizerTraining:
    torch.manual_seed(0)
    cfg = TokenizerConfig(image_size=16, channels=(8, 16), latent_dim=16, codebook_size=32, codebook_dim=8,
                          disc_start_step=disc_start_step, disc_weight=0.5)
    return TokenizerTraining(VQTokenizer(cfg), usage_window)


def test_generator_and_discriminator_gradients_are_separated():
    """One backward of the summed loss: the adversarial term reaches only the tokenizer, the hinge
    loss only the discriminator, and together they are the two losses' separate gradients."""
    model = gan_training(disc_start_step=0)
    frames = torch.rand(4, 3, 16, 16) * 2 - 1
    model({"frames": frames})  # k-means initialisation (the EMA codebook changes on every training batch)
    model.eval()  # no codebook update: every forward below sees the same tokenizer

    def grads(loss: torch.Tensor) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        model.zero_grad(set_to_none=True)
        loss.backward()
        as_list = lambda module: [p.grad.clone() if p.grad is not None else torch.zeros_like(p) for p in module.parameters()]  # noqa: E731
        return as_list(model.tokenizer), as_list(model.discriminator)

    from torch.func import functional_call

    out = model({"frames": frames})
    tok_total, disc_total = grads(out["loss"])
    recon = model.tokenizer({"frames": frames})["recon"]
    frozen = {n: p.detach() for n, p in model.discriminator.named_parameters()}
    g_tok, g_disc = grads(-functional_call(model.discriminator, frozen, (recon,)).mean())
    assert all(torch.all(g == 0) for g in g_disc) and any(torch.any(g != 0) for g in g_tok)
    from maskvit.tokenizer import hinge_d_loss

    recon = model.tokenizer({"frames": frames})["recon"]
    d_tok, d_disc = grads(hinge_d_loss(model.discriminator(frames), model.discriminator(recon.detach())))
    assert all(torch.all(g == 0) for g in d_tok) and any(torch.any(g != 0) for g in d_disc)
    rec_tok, _ = grads(model.tokenizer({"frames": frames})["loss"])
    for total, rec, g in zip(tok_total, rec_tok, g_tok):
        assert torch.allclose(total, rec + 0.5 * g, atol=1e-6)
    for total, d in zip(disc_total, d_disc):
        assert torch.allclose(total, d, atol=1e-6)


def test_adversarial_weight_switches_on_at_disc_start_step():
    model = gan_training(disc_start_step=3)
    frames = torch.rand(4, 3, 16, 16) * 2 - 1
    model({"frames": frames})
    model.eval()
    for step, weight in ((0, 0.0), (2, 0.0), (3, 0.5), (10, 0.5)):
        model.set_step(step)
        out = model({"frames": frames})
        reconstruction = model.tokenizer({"frames": frames})["loss"]
        assert model.adversarial_weight() == weight and out["adv_weight"] == weight
        expected = reconstruction + weight * out["g_loss"] + (out["d_loss"] if weight else 0.0)
        assert torch.allclose(out["loss"], expected, atol=1e-6)
    model.zero_grad(set_to_none=True)
    model.set_step(2)
    model({"frames": frames})["loss"].backward()  # before the start the discriminator does not learn
    assert all(torch.all(p.grad == 0) for p in model.discriminator.parameters())
    assert gan_training(disc_start_step=-1).discriminator is None  # < 0: no discriminator at all


def tokenizer_train_config(run_dir, **kw):
    from stp.config import from_dict
    from stp.train import TrainConfig

    config = {"batch_size": 8, "max_steps": 40, "run_dir": str(run_dir), "amp": "none", "seed": 1, "log_every": 10, "deterministic": True,
              "checkpoint_every": 1000, "data": {"num_workers": 0},
              "optim": {"lr": 2e-3, "min_lr": 2e-3, "weight_decay": 0.0, "betas": [0.5, 0.9], "warmup_steps": 0}}
    config.update(kw)
    return from_dict(TrainConfig, config)


def test_tokenizer_trains_through_the_one_loop(tmp_path):
    """stp.train.train on moving-square frames: reconstruction falls, usage and the GAN terms are in metrics.jsonl."""
    import json as _json

    from stp.train import train

    frames = moving_square_videos(8, 4, 16).flatten(0, 1)  # 32 frames, 4 steps per epoch
    model = gan_training(disc_start_step=20, usage_window=4)  # usage over one epoch
    checkpoint = train(model, FrameDataset(frames), tokenizer_train_config(tmp_path))
    records = [_json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records] == [10, 20, 30, 40]
    assert records[-1]["l1"] + records[-1]["l2"] < 0.5 * (records[0]["l1"] + records[0]["l2"]), records
    assert [r["adv_weight"] for r in records] == [0.0, 0.0, 0.5, 0.5]
    assert all(0 < r["code_usage"] <= 1 and r["perplexity"] >= 1 for r in records)
    assert checkpoint.name == "step_00000040" and _json.loads((checkpoint / "config.json").read_text())["objective"] == "maskvit_tokenizer"


def test_tokenizer_resume_through_the_loop_is_exact(tmp_path):
    """Killed after the step-6 checkpoint (the discriminator starts at 4): resuming ends with the same weights."""
    import shutil

    from stp.checkpoint import read_checkpoint
    from stp.train import train

    frames = moving_square_videos(8, 3, 16).flatten(0, 1)  # 24 frames, batch 8: 3 steps per epoch, resume mid-epoch
    full = train(gan_training(4), FrameDataset(frames), tokenizer_train_config(tmp_path / "full", max_steps=10, checkpoint_every=6, keep_last=5))
    interrupted = tmp_path / "interrupted"
    shutil.copytree(tmp_path / "full", interrupted)
    shutil.rmtree(interrupted / "checkpoints" / "step_00000010")
    resumed = train(gan_training(4), FrameDataset(frames), tokenizer_train_config(interrupted, max_steps=10, checkpoint_every=6, keep_last=5),
                    resume=True)
    a, b = read_checkpoint(full)[0], read_checkpoint(resumed)[0]
    assert a.keys() == b.keys() and any(k.startswith("discriminator.") for k in a) and "window_counts" in a
    for name in a:
        assert torch.equal(a[name], b[name]), name


def test_maskvit_checkpoint_as_frozen_encoder(tmp_path):
    torch.manual_seed(0)
    tok = VQTokenizer(TokenizerConfig(image_size=32, channels=(8, 16, 16), latent_dim=16, codebook_size=32, codebook_dim=8))
    tok({"frames": torch.rand(4, 3, 32, 32) * 2 - 1})  # k-means initialisation of the codebook
    model = MaskViT(tiny_cfg(depth=2, action_dim=3))
    path = tmp_path / "maskvit.safetensors"
    save_maskvit(path, model, tok)
    assert is_maskvit_checkpoint(path)
    encoder = load_encoder(path)  # the project's loader dispatches to maskvit.model.encoder_from_checkpoint
    assert encoder.name == "maskvit:maskvit:clip-block1of2-mean"
    frames = torch.randint(0, 256, (3, 48, 48, 3), dtype=torch.uint8)  # resized to 32 by preprocess
    x = encoder.preprocess(frames)
    assert x.shape == (3, 3, 32, 32) and x.min() >= -1 and x.max() <= 1
    features = encoder(x)
    assert features.shape == (3, encoder.embed_dim)
    assert not any(p.requires_grad for p in encoder.parameters())
    encoder.train()
    assert not encoder.backbone.training and not encoder.backbone.tokenizer.training
    # stp attention works on it: mean over queries of the last spatial-window layer, per head on the token grid
    from eval.attention import attention_maps

    maps = attention_maps(encoder, x)
    assert maps.shape == (3, model.cfg.num_heads, model.cfg.grid, model.cfg.grid)
    assert torch.allclose(maps.sum(dim=(-2, -1)), torch.ones(3, model.cfg.num_heads), atol=1e-5)
    assert torch.allclose(encoder(x), features, atol=1e-5)  # capture switched off again, same output


def test_trunk_readout_reads_the_context_frame_of_a_training_shaped_clip(tmp_path):
    """Issue 17: the default read-out runs the frame as the context of a [MASK]ed clip of the training
    length (the shapes and positions the model was trained on) to an intermediate block, and pools
    the context frame's tokens; `spatial` keeps a pooled layout; the earlier read-out stays selectable;
    read-outs differ in the encoder's fingerprint (embedding caches)."""
    import torch.nn.functional as F

    from maskvit.model import ReadoutConfig, encoder_from_checkpoint

    torch.manual_seed(0)
    tok = VQTokenizer(TokenizerConfig(image_size=32, channels=(8, 16, 16), latent_dim=16, codebook_size=32, codebook_dim=8))
    tok({"frames": torch.rand(4, 3, 32, 32) * 2 - 1})
    model = MaskViT(tiny_cfg(depth=2, action_dim=3)).eval()
    path = tmp_path / "m.safetensors"
    save_maskvit(path, model, tok)
    x = torch.rand(2, 3, 32, 32) * 2 - 1
    codes = tok.eval().encode(x)
    # by hand: clip [frame, MASK, MASK, MASK], zero actions, block 1 of 2, the context frame's tokens
    tokens = torch.cat([codes[:, None], torch.full((2, 3, 8, 8), model.mask_id)], dim=1)
    h = model.token_embed(tokens) + model.pos_embed_space + model.pos_embed_time + model.action_embed(torch.zeros(2, 4, 3))[:, :, None, None]
    h = F.layer_norm(model.blocks[0](h)[:, 0], (32,))
    default = encoder_from_checkpoint(path)
    assert torch.allclose(default(x), h.mean(dim=(1, 2)), atol=1e-5)
    spatial = encoder_from_checkpoint(path, ReadoutConfig(pool="spatial", pool_grid=2))
    assert spatial.embed_dim == 4 * 32
    assert torch.allclose(spatial(x), F.adaptive_avg_pool2d(h.permute(0, 3, 1, 2), 2).flatten(1), atol=1e-5)
    earlier = encoder_from_checkpoint(path, ReadoutConfig(block=0, clip=False))
    ref = model.features(codes[:, None], torch.zeros(2, 1, 3)).mean(dim=(1, 2, 3))
    assert torch.allclose(earlier(x), ref, atol=1e-5)
    assert len({default.fingerprint, spatial.fingerprint, earlier.fingerprint}) == 3
    # `stp.load_encoder` (and so `stp bc encoder_options={readout: {...}}`) passes the read-out through.
    assert load_encoder(path, readout={"block": 0, "clip": False}).fingerprint == earlier.fingerprint
    assert load_encoder(path).fingerprint == default.fingerprint
    with pytest.raises(ConfigError, match="encoder_options.readout"):
        load_encoder(path, readout={"blocks": 1})
    with pytest.raises(ValueError, match="readout.pool_grid 3 must divide the token grid 8"):
        encoder_from_checkpoint(path, ReadoutConfig(pool="spatial", pool_grid=3))


# ------------------------------------------------------------------ tiny overfit
def moving_square_videos(n: int, T: int, size: int, side: int = 4, speed: int = 2) -> torch.Tensor:
    """(n, T, 3, size, size) in [-1, 1]: a coloured square moving right `speed` px per frame."""
    videos = torch.full((n, T, 3, size, size), -1.0)
    for i in range(n):
        y0, x0 = 1 + 3 * (i % 4), 1 + (i // 4)
        for t in range(T):
            x = x0 + speed * t
            videos[i, t, :, y0 : y0 + side, x : x + side] = torch.tensor([1.0, 0.2, -0.4]).view(3, 1, 1)
    return videos


def psnr(a: torch.Tensor, b: torch.Tensor) -> float:
    mse = ((a.clamp(-1, 1) - b) ** 2).mean().item()
    return 10 * math.log10(4.0 / max(mse, 1e-10))


@pytest.mark.slow
def test_tiny_model_overfits_tiny_video_set():
    torch.manual_seed(0)
    videos = moving_square_videos(8, 4, 16)  # 16 px frames -> 8 x 8 codes (x2 tokenizer, to stay fast)
    tok = VQTokenizer(TokenizerConfig(image_size=16, channels=(16, 32), latent_dim=32, codebook_size=64, codebook_dim=8))
    opt = torch.optim.Adam(tok.parameters(), lr=2e-3)
    frames = videos.flatten(0, 1)
    for _ in range(120):
        out = tok({"frames": frames})
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
    tok.eval()
    codes = tokenize_clips(tok, videos)  # (8, 4, 8, 8)
    model = MaskViT(tiny_cfg(codebook_size=64, embed_dim=64, depth=2, num_heads=4))
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3)
    losses = []
    for _ in range(200):
        out = model({"tokens": codes})
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        losses.append(out["loss"].item())
    assert np.mean(losses[-20:]) < 0.25 * np.mean(losses[:20])
    model.eval()
    pred, _ = model.predict(codes, steps=8, schedule="cosine", temperature=1.0, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        pred_frames = tok.decode(pred[:, 1:].flatten(0, 1)).reshape(8, 3, 3, 16, 16)
    truth = videos[:, 1:]
    copy_last = videos[:, :1].expand_as(truth)
    assert psnr(pred_frames, truth) > psnr(copy_last, truth) + 3.0


def test_every_profile_validates_at_load_for_every_stage():
    """Issue 17: the GPU profile crashed at planning time (frames 16, horizon 10) after training; load
    now checks each stage's needs, planning included, and names the keys."""
    from maskvit.config import MaskViTRunConfig
    from stp.config import ConfigError, load_config

    for name in ("maskvit/cpu", "maskvit/gpu"):
        cfg = load_config(MaskViTRunConfig, name)
        assert cfg.plan.horizon == cfg.model.frames - cfg.model.context_frames
    gpu = load_config(MaskViTRunConfig, "maskvit/gpu")
    assert (gpu.model.frames, gpu.model.context_frames, gpu.model.depth, gpu.plan.horizon) == (12, 2, 8, 10)  # RoboNet column + Table 6
    with pytest.raises(ConfigError, match="plan.horizon 10 != model.frames - model.context_frames = 16 - 2"):
        load_config(MaskViTRunConfig, "maskvit/gpu", ["model.frames=16", "videos.frames=16", "model.spatiotemporal_window=[16,4,4]"])
    with pytest.raises(ConfigError, match="plan.prediction must be 'argmax' or 'sample'"):
        load_config(MaskViTRunConfig, "maskvit/cpu", ["plan.prediction=greedy"])
    with pytest.raises(ConfigError, match="plan.cost_draws must be >= 1"):
        load_config(MaskViTRunConfig, "maskvit/cpu", ["plan.cost_draws=3"])  # argmax is deterministic: one draw


@pytest.mark.slow
def test_gpu_profile_runs_every_stage(tmp_path):
    """configs/maskvit/gpu.yaml runs one step of every stage: videos -> tokenizer -> transformer ->
    predict -> plan (all four policies), at the profile's widths (192-channel VQ-GAN, 768-dim
    transformer), clip length (12 = 2 context + 10), windows and planning horizon. Shrunk only so a CPU
    runs it: one block instead of eight, one optimizer step per network, few videos, batches, samples."""
    import json as _json

    from maskvit.config import MaskViTRunConfig
    from maskvit.pipeline import step_plan, step_predict, step_tokenizer, step_train, step_videos
    from stp.config import load_config

    shrink = [
        f"run_dir={tmp_path}", "videos.episodes=2", "held_out_episodes=1",
        "tokenizer_train.batch_size=4", "tokenizer_train.max_steps=1", "model.depth=1", "train.batch_size=2", "train.max_steps=1",
        "train.optim.warmup_steps=0", "decode.steps=2", "plan.samples=2", "plan.iterations=1", "plan.episodes=1", "plan.episode_steps=3",
    ]
    cfg = load_config(MaskViTRunConfig, "maskvit/gpu", shrink)
    assert (cfg.tokenizer.channels[0], cfg.model.embed_dim, cfg.model.frames, cfg.plan.horizon, cfg.plan.decode_steps) == (192, 768, 12, 10, 5)
    step_videos(cfg)
    step_tokenizer(cfg)
    step_train(cfg)
    metrics = step_predict(cfg, None, media=1)
    assert metrics["frames"] == 12 and metrics["context_frames"] == 2 and math.isfinite(metrics["maskvit"]["psnr"])
    records = step_plan(cfg, None)
    assert sorted(r["policy"] for r in records) == ["maskvit_cem", "oracle_cem", "oracle_tokenizer_cem", "random"]
    assert all(math.isfinite(r["final_distance"]) for r in records)
    assert _json.loads((tmp_path / "plan_results.jsonl").read_text().splitlines()[0])["horizon"] == 10


# ------------------------------------------------------------------ planning
def test_correlated_noise_follows_the_recursion():
    from maskvit.plan import correlated_noise

    std = torch.full((6, 2), 0.5)
    gen = torch.Generator().manual_seed(0)
    n = correlated_noise(std, 4000, beta=0.3, generator=gen)
    u = torch.randn(4000, 6, 2, generator=torch.Generator().manual_seed(0)) * std
    expected = u.clone()
    for i in range(1, 6):
        expected[:, i] = 0.7 * u[:, i] + 0.3 * expected[:, i - 1]
    assert torch.allclose(n, expected)
    lag1 = torch.corrcoef(torch.stack([n[:, 2, 0], n[:, 3, 0]]))[0, 1]
    assert 0.3 < lag1 < 0.6  # correlated across time (0.3 / sqrt(0.7^2 + 0.3^2 (..)) ~ 0.4)


def test_cem_finds_the_minimum_of_a_quadratic():
    from maskvit.plan import cem_optimize

    target = torch.tensor([[0.5, -0.3], [0.1, 0.8], [-0.6, 0.2]])
    cost = lambda a: ((a - target) ** 2).sum(dim=(1, 2))  # noqa: E731
    plan, mean, best = cem_optimize(cost, (3, 2), samples=256, iterations=6, elite_fraction=0.05, beta=0.3,
                                    generator=torch.Generator().manual_seed(0))
    assert best[-1] < best[0]
    assert (plan - target).abs().max() < 0.15 and (mean - target).abs().max() < 0.15
    assert cost(plan[None])[0] == pytest.approx(best[-1])  # the returned plan is the last iteration's best sample


def _reach_env(camera: str = "corner"):
    from maskvit.sim import VideoConfig, make_env

    return make_env(VideoConfig(task="reach", image_size=32, camera=camera))


def test_simulator_cost_is_zero_at_the_goal_and_leaves_the_env_untouched():
    """The oracle cost of the actions that produced the goal frame has a zero last-step term."""
    from maskvit.plan import SimulatorCost, pixel_cost
    from maskvit.sim import frame_of, step_env
    from maskvit.tokenizer import to_model_range

    env = _reach_env()
    try:
        obs = env.reset(5)
        start = env.snapshot()
        actions = torch.tensor([[1.0, 0.0, 0.0, 0.0], [1.0, 0.0, -1.0, 0.0], [0.0, -1.0, 0.0, 0.0]])
        frames = [frame_of(step_env(env, a.numpy(), 4)[0]) for a in actions]
        goal = frames[-1]
        env.restore(start)
        cost = SimulatorCost(env, action_repeat=4, last_step_weight=10.0)
        cost.set_state([frame_of(obs)], [], goal)
        others = torch.rand(5, 3, 4) * 2 - 1
        values = cost(torch.cat([actions[None], others]))
        truth = to_model_range(torch.from_numpy(np.stack(frames)))[None]
        assert torch.allclose(values[0], pixel_cost(truth, to_model_range(torch.from_numpy(goal)), 10.0)[0])
        assert values[0] == pytest.approx(pixel_cost(truth[:, :2], to_model_range(torch.from_numpy(goal)), 1.0)[0].item(), abs=1e-6)
        assert (values[1:] > values[0]).all()
        # the env is back at the start: the same actions reproduce the same frames
        again = [frame_of(step_env(env, a.numpy(), 4)[0]) for a in actions]
        assert all(np.array_equal(x, y) for x, y in zip(again, frames))
    finally:
        env.close()


def test_oracle_cem_moves_the_arm_towards_a_goal_frame():
    """CEM with the simulator as predictor plans a short reach: its plan costs less than doing nothing."""
    from maskvit.plan import SimulatorCost, cem_optimize
    from maskvit.sim import frame_of, step_env

    env = _reach_env()
    try:
        obs = env.reset(7)
        start = env.snapshot()
        hand0 = env.raw_observation[:3].copy()
        for a in ([0.0, 1.0, 0.0, 0.0],) * 3:
            goal_obs, _ = step_env(env, np.array(a, dtype=np.float32), 4)
        hand_goal = env.raw_observation[:3].copy()
        env.restore(start)
        cost = SimulatorCost(env, action_repeat=4, last_step_weight=10.0)
        cost.set_state([frame_of(obs)], [], frame_of(goal_obs))
        plan, _, best = cem_optimize(cost, (3, 4), samples=24, iterations=3, elite_fraction=0.15, beta=0.3,
                                  generator=torch.Generator().manual_seed(0))
        assert best[-1] <= best[0] and best[-1] < cost(torch.zeros(1, 3, 4))[0]
        for a in plan.numpy():
            step_env(env, a, 4)
        hand = env.raw_observation[:3]
        assert np.linalg.norm(hand - hand_goal) < np.linalg.norm(hand0 - hand_goal)
    finally:
        env.close()


def test_reported_distance_is_the_one_reach_success_uses():
    from maskvit.sim import goal_distance, step_env

    env = _reach_env()
    try:
        env.reset(3)
        assert goal_distance(env) > 0.05
        assert not step_env(env, np.zeros(4, np.float32), 1)[0].success
        # the env's success flag switches exactly where this distance crosses 5 cm
        env.reset(3)
        from maskvit.sim import approach_action

        for _ in range(40):
            obs, _ = step_env(env, approach_action(env, gain=2.0), 1)
            assert obs.success == (goal_distance(env) <= 0.05)
    finally:
        env.close()


@pytest.mark.parametrize("seed", [1000, 1001, 1002, 1003, 1004, 1005])
def test_goal_image_has_the_tool_centre_well_inside_the_success_region(seed):
    """Issue 17: the scripted expert's goal state leaves the tool centre 4.9-5.0 cm from the target (the
    success boundary); the goal image must show a state well inside it, and be rendered from that state."""
    from maskvit.plan import goal_image
    from maskvit.sim import frame_of, goal_distance

    env = _reach_env()
    try:
        frame, distance = goal_image(env, seed, repeat=4, tolerance=0.01)
        assert distance <= 0.01 and distance == pytest.approx(goal_distance(env))
        assert np.array_equal(frame, frame_of(env.restore(env.snapshot())))  # the image of the state it reports
    finally:
        env.close()


def test_random_videos_warm_up_and_refuse_stale_files(tmp_path):
    from dataclasses import replace

    from maskvit.sim import VideoConfig, collect_random_videos, videos_or_collect

    cfg = VideoConfig(task="reach", episodes=3, frames=2, image_size=16, camera="corner")
    plain = collect_random_videos(cfg)
    warm = videos_or_collect(tmp_path / "v.npz", replace(cfg, warmup_steps=6))
    assert warm["frames"].shape == plain["frames"].shape == (3, 2, 16, 16, 3)
    # some episode starts after warm-up steps, away from the reset pose that every plain video starts at
    assert any(not np.array_equal(w[0], p[0]) for w, p in zip(warm["frames"], plain["frames"]))
    assert np.array_equal(videos_or_collect(tmp_path / "v.npz", replace(cfg, warmup_steps=6))["frames"], warm["frames"])
    with pytest.raises(ValueError, match="v.npz was collected with other settings \\(warmup_steps: 6 there, 0 now\\)"):
        videos_or_collect(tmp_path / "v.npz", cfg)


def test_unknown_planning_policy_is_a_clear_error(tmp_path):
    from maskvit.config import MaskViTRunConfig, PlanConfig
    from maskvit.plan import evaluate_planning
    from maskvit.sim import VideoConfig
    from stp.config import ConfigError, load_config

    with pytest.raises(ValueError, match="plan.policies: unknown \\['mpc'\\]"):
        evaluate_planning(None, None, VideoConfig(), PlanConfig(policies=["mpc"]), tmp_path / "r.jsonl")
    with pytest.raises(ConfigError, match="plan.policies: unknown \\['mpc'\\]"):
        load_config(MaskViTRunConfig, "maskvit/cpu", ["plan.policies=[mpc]"])


@pytest.mark.slow
def test_cli_pipeline_end_to_end(tmp_path):
    """videos -> tokenizer -> stp.train loop -> predict (media + PSNR/SSIM) -> plan, at toy size."""
    import json as _json

    from stp.cli import main

    overrides = [
        f"run_dir={tmp_path}", "videos.episodes=4", "videos.frames=3", "videos.image_size=16", "held_out_episodes=2",
        "tokenizer.image_size=16", "tokenizer.channels=[8,16]", "tokenizer.latent_dim=16", "tokenizer.codebook_size=32",
        "tokenizer.codebook_dim=8", "tokenizer_train.max_steps=10", "tokenizer_train.batch_size=6", "tokenizer_train.log_every=5",
        "model.codebook_size=32", "model.frames=3", "model.grid=8", "model.embed_dim=16", "model.depth=1", "model.num_heads=2",
        "model.spatial_window=[1,8,8]", "model.spatiotemporal_window=[3,4,4]", "train.batch_size=2", "train.max_steps=4",
        "train.checkpoint_every=2", "decode.steps=3", "plan.horizon=2", "plan.samples=4", "plan.iterations=1",
        "plan.episode_steps=2", "plan.replan_every=2", "plan.decode_steps=2", "plan.episodes=1",
    ]
    for step in ("tokenizer", "train", "predict", "plan"):
        assert main(["maskvit", step, *overrides]) == 0
    usage = [_json.loads(line) for line in (tmp_path / "tokenizer" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in usage] == [5, 10] and all(0 < r["code_usage"] <= 1 and r["perplexity"] >= 1 for r in usage)
    assert (tmp_path / "tokenizer.safetensors").is_file() and (tmp_path / "tokenizer" / "checkpoints" / "step_00000010").is_dir()
    assert (tmp_path / "transformer" / "metrics.jsonl").is_file()
    assert list((tmp_path / "token_cache").glob("tokens-*.pt"))
    metrics = _json.loads((tmp_path / "predict" / "metrics.json").read_text())
    assert metrics["videos"] == 2 and metrics["maskvit"]["psnr"] > 0 and -1 <= metrics["copy_last_frame"]["ssim"] <= 1
    assert metrics["lpips"].startswith("not computed") and metrics["fvd"].startswith("not computed")
    assert (tmp_path / "predict" / "strip_000.png").is_file() and (tmp_path / "predict" / "video_000.gif").is_file()
    records = [_json.loads(line) for line in (tmp_path / "plan_results.jsonl").read_text().splitlines()]
    assert sorted(r["policy"] for r in records) == ["maskvit_cem", "oracle_cem", "oracle_tokenizer_cem", "random"]
    assert all(r["goal_distance"] <= 0.01 for r in records)
    assert [(r["prediction"], r["cost_draws"]) for r in records if r["policy"] == "maskvit_cem"] == [("argmax", 1)]
    # rerunning resumes: nothing is redone or appended
    assert main(["maskvit", "plan", *overrides]) == 0
    assert len((tmp_path / "plan_results.jsonl").read_text().splitlines()) == 4
    with pytest.raises(ValueError, match="other settings \\(samples: 4 there, 5 now\\)"):
        main(["maskvit", "plan", *overrides, "plan.samples=5"])


@pytest.mark.slow
def test_cli_trains_on_stp_data_video_folders(tmp_path):
    """frames_from: data reads clips through stp.data (here mp4 folders) for training and held-out prediction."""
    import json as _json

    import av

    from stp.cli import main

    videos = ((moving_square_videos(6, 8, 16, side=4, speed=1) + 1) * 127.5).round().to(torch.uint8).permute(0, 1, 3, 4, 2).numpy()
    for split, ids in (("train", range(4)), ("heldout", range(4, 6))):
        folder = tmp_path / split
        folder.mkdir()
        for i in ids:
            with av.open(str(folder / f"clip{i}.mp4"), "w") as container:
                stream = container.add_stream("libx264", rate=10)
                stream.width, stream.height, stream.pix_fmt, stream.options = 16, 16, "yuv420p", {"crf": "8"}
                for frame in videos[i]:
                    for packet in stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="rgb24")):
                        container.mux(packet)
                for packet in stream.encode():
                    container.mux(packet)
    data = lambda split: [  # noqa: E731
        f"{split}.sources=[{{kind: videos, path: {tmp_path / ('train' if split == 'data' else 'heldout')}}}]",
        f"{split}.image_size=16", f"{split}.frame_interval=1", f"{split}.sampling=fixed", f"{split}.augment.enabled=false",
        f"{split}.num_workers=0", f"{split}.cache_dir={tmp_path / 'index'}",
    ]
    overrides = [
        f"run_dir={tmp_path / 'run'}", "frames_from=data", *data("data"), *data("heldout_data"),
        "tokenizer.image_size=16", "tokenizer.channels=[8,16]", "tokenizer.latent_dim=16", "tokenizer.codebook_size=32",
        "tokenizer.codebook_dim=8", "tokenizer_train.max_steps=5", "tokenizer_train.batch_size=6",
        "model.codebook_size=32", "model.frames=3", "model.grid=8", "model.embed_dim=16", "model.depth=1", "model.num_heads=2",
        "model.spatial_window=[1,8,8]", "model.spatiotemporal_window=[3,4,4]", "model.action_dim=0",
        "train.batch_size=2", "train.max_steps=2", "decode.steps=2",
    ]
    for step in ("tokenizer", "train", "predict"):
        assert main(["maskvit", step, *overrides]) == 0
    metrics = _json.loads((tmp_path / "run" / "predict" / "metrics.json").read_text())
    assert metrics["videos"] == 2 and metrics["frames"] == 3


def _planning_model(context_frames: int = 1):
    torch.manual_seed(0)
    model = MaskViT(tiny_cfg(codebook_size=16, frames=4, grid=4, spatial_window=(1, 4, 4), spatiotemporal_window=(4, 2, 2),
                             action_dim=4, context_frames=context_frames)).eval()
    tokenizer = VQTokenizer(TokenizerConfig(image_size=16, channels=(8, 16, 16), latent_dim=8, codebook_size=16, codebook_dim=4))
    tokenizer({"frames": torch.rand(8, 3, 16, 16) * 2 - 1})  # k-means initialises the codebook on the first batch
    return model, tokenizer.eval()


def test_argmax_planning_predictions_are_deterministic_and_sampled_costs_average_draws():
    """Issue 17: with `prediction: argmax` (and no Gumbel noise) two generators give the same costs, so
    CEM ranks actions; sampled ids differ between generators, and `draws` averages several predictions."""
    from maskvit.plan import VisualCost

    model, tokenizer = _planning_model()
    rng = np.random.default_rng(0)
    frame, goal = (rng.integers(0, 256, size=(16, 16, 3), dtype=np.uint8) for _ in range(2))
    actions = torch.rand(6, 3, 4) * 2 - 1

    def costs(seed: int, sample_temperature: float, draws: int = 1) -> torch.Tensor:
        cost = VisualCost(model, tokenizer, decode_steps=2, last_step_weight=10.0, generator=torch.Generator().manual_seed(seed),
                          temperature=0.0, sample_temperature=sample_temperature, draws=draws)
        cost.set_state([frame], [], goal)
        return cost(actions)

    assert torch.equal(costs(0, 0.0), costs(1, 0.0))
    assert not torch.equal(costs(0, 1.0), costs(1, 1.0))
    # the mean over 3 draws is the mean of the 3 single-draw costs of the same generator stream
    gen = torch.Generator().manual_seed(5)
    single = VisualCost(model, tokenizer, 2, 10.0, gen, temperature=0.0, sample_temperature=1.0)
    single.set_state([frame], [], goal)
    expected = torch.stack([single(actions) for _ in range(3)]).mean(0)
    assert torch.allclose(costs(5, 1.0, draws=3), expected, atol=1e-6)


def test_planning_feeds_two_context_frames_and_the_action_between_them():
    """A model with 2 context frames (Table 6's planner) sees the previous and the current frame, and the
    previous action at the first position; the horizon is frames - context_frames."""
    from maskvit.plan import VisualCost

    model, tokenizer = _planning_model(context_frames=2)
    seen = {}
    predict = model.predict

    def spy(tokens, actions, **kw):
        seen.update(tokens=tokens.clone(), actions=actions.clone())
        return predict(tokens, actions, **kw)

    model.predict = spy
    rng = np.random.default_rng(1)
    previous, current, goal = (rng.integers(0, 256, size=(16, 16, 3), dtype=np.uint8) for _ in range(3))
    cost = VisualCost(model, tokenizer, decode_steps=2, last_step_weight=10.0)
    last_action = np.array([0.5, -0.5, 0.25, 0.0], np.float32)
    cost.set_state([previous, current], [last_action], goal)
    plan = torch.rand(3, 2, 4) * 2 - 1
    assert cost(plan).shape == (3,)
    codes = tokenizer.encode(torch.from_numpy(np.stack([previous, current])).permute(0, 3, 1, 2).float() / 127.5 - 1)
    assert torch.equal(seen["tokens"][:, :2], codes.expand(3, -1, -1, -1))
    assert torch.equal(seen["actions"][:, 0], torch.from_numpy(last_action).expand(3, -1))
    assert torch.equal(seen["actions"][:, 1:3], plan) and not seen["actions"][:, 3].any()
    with pytest.raises(ValueError, match="plan horizon 3 must equal the model's frames - context_frames = 4 - 2 = 2"):
        cost(torch.rand(3, 3, 4))


def test_gradient_checkpointing_gives_the_same_loss_and_gradients():
    """`grad_checkpointing` (the paper's full-attention training, Table 2b) recomputes activations, nothing else."""
    grads = []
    for checkpointed in (False, True):
        torch.manual_seed(0)
        model = MaskViT(tiny_cfg(action_dim=2, grad_checkpointing=checkpointed))
        torch.manual_seed(1)
        batch = {"tokens": torch.randint(0, 32, (2, 4, 8, 8)), "actions": torch.rand(2, 4, 2)}
        out = model(batch)
        out["loss"].backward()
        grads.append((out["loss"].detach(), {n: p.grad.clone() for n, p in model.named_parameters()}))
    (loss0, g0), (loss1, g1) = grads
    assert torch.equal(loss0, loss1)
    assert all(torch.allclose(g0[n], g1[n], atol=1e-6) for n in g0)


def test_planning_summary_has_rates_distances_and_bootstrap_intervals():
    from maskvit.plan import summarize

    records = [{"policy": "random", "seed": s, "success": s % 4 == 0, "success_any": s % 2 == 0, "final_distance": 0.1 * (s % 3),
                "wall_s": 1.0} for s in range(20)]
    records += [{**r, "policy": "oracle_cem", "success": True, "success_any": True} for r in records]
    rows = summarize(records)
    assert list(rows) == ["oracle_cem", "random"]  # the ladder's order
    mean, low, high = rows["random"]["success"]
    assert mean == pytest.approx(5 / 20) and 0 <= low < mean < high <= 1
    assert rows["random"]["success_any"][0] == pytest.approx(0.5)
    assert rows["random"]["final_distance"][0] == pytest.approx(np.mean([0.1 * (s % 3) for s in range(20)]))
    assert rows["oracle_cem"]["success"] == (1.0, 1.0, 1.0) and rows["oracle_cem"]["episodes"] == 20
