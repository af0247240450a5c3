"""Iterative (MaskGIT / MaskViT) decoding, and the autoregressive baseline of the same model.

Tokens are flat (B, N) long tensors; unknown positions hold the [MASK] id. `logits_fn(tokens)`
returns (B, N, K) logits over the codebook. Iterative decoding follows google-research/maskgit
`parallel_decode` with MaskViT's annealed Gumbel confidence:

    ratio      = (t + 1) / T
    sampled    ~ softmax(logits)            (known tokens keep their id, confidence +inf)
    confidence = log p(sampled) + temperature * (1 - ratio) * Gumbel(0, 1)
    mask_len   = min(floor(N_unknown_initially * gamma(ratio)), N_unknown_now - 1)
    re-mask the mask_len least confident tokens

so after T steps every token is fixed, at least one token is fixed per step, and a fixed token is
never changed again.
"""

from __future__ import annotations

import math
from typing import Callable

import torch

LogitsFn = Callable[[torch.Tensor], torch.Tensor]


def _exponential(r: float, n: int) -> float:
    # maskgit "exp": 1 - N^{-(1 - r)}; exactly 1 at r = 0 and 0 at r = 1 after the rescale below.
    n = max(n, 2)
    return (1 - n ** (-(1 - r))) / (1 - 1 / n)


SCHEDULES: dict[str, Callable[[float, int], float]] = {
    # concave (above the line 1 - r): slow at first, fast at the end; the paper's best
    "cosine": lambda r, n: math.cos(math.pi / 2 * r),
    "square": lambda r, n: 1 - r**2,
    "cubic": lambda r, n: 1 - r**3,
    "exponential": _exponential,
    "linear": lambda r, n: 1 - r,
    # convex
    "square_root": lambda r, n: 1 - math.sqrt(r),
}


def gamma(schedule: str, ratio: float, n_unknown: int = 256) -> float:
    """Mask schedule gamma(ratio) in [0, 1], gamma(0) = 1, gamma(1) = 0."""
    if schedule not in SCHEDULES:
        raise ValueError(f"unknown mask schedule {schedule!r}; expected one of {sorted(SCHEDULES)}")
    return min(1.0, max(0.0, SCHEDULES[schedule](ratio, n_unknown)))


def mask_lengths(n_unknown: int, steps: int, schedule: str) -> list[int]:
    """Tokens still masked after each of the `steps` iterations (the schedule, before the progress clamp)."""
    return [math.floor(n_unknown * gamma(schedule, (t + 1) / steps, n_unknown)) for t in range(steps)]


def top_p_filter(logits: torch.Tensor, top_p: float) -> torch.Tensor:
    """Nucleus filtering: keep the smallest set of tokens whose probability reaches top_p."""
    if top_p >= 1.0:
        return logits
    sorted_logits, order = logits.sort(dim=-1, descending=True)
    cum = sorted_logits.softmax(-1).cumsum(-1)
    drop_sorted = cum - sorted_logits.softmax(-1) > top_p  # keep the token that crosses top_p
    drop = drop_sorted.scatter(-1, order, drop_sorted)
    return logits.masked_fill(drop, float("-inf"))


def sample_tokens(logits: torch.Tensor, sample_temperature: float, top_p: float, generator) -> tuple[torch.Tensor, torch.Tensor]:
    """One id per position; returns (ids, log-probability of each id under the unscaled softmax for argmax).

    sample_temperature > 0: sampled from softmax(logits / sample_temperature) (top-p filtered);
    sample_temperature = 0: the argmax id (deterministic; the planner's choice, so that CEM ranks
    actions, not sampling noise).
    """
    if sample_temperature < 0:
        raise ValueError(f"sample_temperature must be >= 0, got {sample_temperature}")
    if sample_temperature == 0:
        logp = logits.float().log_softmax(-1)
        ids = logp.argmax(-1)
        return ids, logp.gather(-1, ids.unsqueeze(-1)).squeeze(-1)
    logits = top_p_filter(logits.float() / sample_temperature, top_p)
    logp = logits.log_softmax(-1)
    flat = logp.exp().reshape(-1, logp.shape[-1])
    ids = torch.multinomial(flat, 1, generator=generator).reshape(logp.shape[:-1])
    return ids, logp.gather(-1, ids.unsqueeze(-1)).squeeze(-1)


@torch.no_grad()
def iterative_decode(
    logits_fn: LogitsFn,
    tokens: torch.Tensor,
    mask_id: int,
    steps: int = 12,
    schedule: str = "cosine",
    temperature: float = 4.5,
    sample_temperature: float = 1.0,
    top_p: float = 1.0,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, dict]:
    """Fill every [MASK] of `tokens` (B, N) in `steps` forward passes.

    Returns the decoded tokens and {"forward_passes", "unknown_per_step" (list of (B,) counts after
    each step)}.
    """
    if steps < 1:
        raise ValueError(f"decoding steps must be >= 1, got {steps}")
    tokens = tokens.clone()
    unknown = tokens == mask_id
    n0 = unknown.sum(-1)  # (B,)
    history = []
    passes = 0
    for t in range(steps):
        if not unknown.any():
            break
        ratio = (t + 1) / steps
        logits = logits_fn(tokens)
        passes += 1
        sampled, logp = tokens.clone(), torch.zeros(tokens.shape, device=tokens.device)
        sampled[unknown], logp[unknown] = sample_tokens(logits[unknown], sample_temperature, top_p, generator)  # unknown only
        u = torch.rand(logp.shape, generator=generator, device=logp.device).clamp_(1e-20, 1 - 1e-7)
        gumbel = -torch.log(-torch.log(u))
        confidence = logp + temperature * (1 - ratio) * gumbel
        confidence = confidence.masked_fill(~unknown, float("inf"))
        g = torch.tensor([gamma(schedule, ratio, int(n)) for n in n0.tolist()], device=tokens.device)
        mask_len = torch.floor(n0.double() * g.double()).long()
        mask_len = torch.minimum(mask_len, (unknown.sum(-1) - 1).clamp(min=0))
        ranks = confidence.argsort(-1).argsort(-1)  # 0 = least confident
        remask = ranks < mask_len.unsqueeze(-1)
        tokens = torch.where(remask, torch.full_like(sampled, mask_id), sampled)
        unknown = remask
        history.append(unknown.sum(-1).cpu())
    return tokens, {"forward_passes": passes, "unknown_per_step": history}


@torch.no_grad()
def autoregressive_decode(
    logits_fn: LogitsFn,
    tokens: torch.Tensor,
    mask_id: int,
    sample_temperature: float = 1.0,
    top_p: float = 1.0,
    generator: torch.Generator | None = None,
    max_passes: int | None = None,
) -> tuple[torch.Tensor, dict]:
    """Baseline: fill [MASK] positions one at a time in raster order, one forward pass per token.

    `max_passes` stops early (for timing a few passes and extrapolating); remaining positions stay
    [MASK].
    """
    tokens = tokens.clone()
    unknown = tokens == mask_id
    order = torch.where(unknown, torch.arange(tokens.shape[1], device=tokens.device), tokens.shape[1]).sort(-1).values
    counts = unknown.sum(-1)
    total = int(counts.max())
    if max_passes is not None:
        total = min(total, max_passes)
    rows = torch.arange(tokens.shape[0], device=tokens.device)
    for j in range(total):
        logits = logits_fn(tokens)
        active = counts > j
        pos = order[:, j].clamp(max=tokens.shape[1] - 1)
        ids, _ = sample_tokens(logits[rows, pos], sample_temperature, top_p, generator)
        tokens[rows[active], pos[active]] = ids[active]
    return tokens, {"forward_passes": total}
