"""Numeric precision of training and frozen-encoder inference: the `amp` setting and its `auto` rule.

`amp` is one of `auto`, `bf16`, `fp16`, `none`. `auto` resolves to bf16 where the hardware multiplies
bf16 matrices natively and to fp32 elsewhere: on CUDA GPUs (the MAE / STP recipes' bf16 autocast) and
on CPUs with AMX-BF16 or AVX512-BF16 (Intel Sapphire Rapids and later, AMD Zen 4 and later), detected
at run time. The resolved name ("bf16", "fp16" or "fp32") is what runs and what is recorded: in a
training run's metrics and checkpoint metadata, and as `Encoder.precision`, which evaluation records
and the embedding cache keys on. bf16 means autocast (matrix products in bf16, fp32 weights,
reductions and losses), not bf16 weights.
"""

from __future__ import annotations

import contextlib
import functools
from pathlib import Path

import torch

AMP_CHOICES = ("auto", "bf16", "fp16", "none")
DTYPES: dict[str, torch.dtype | None] = {"fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16}


@functools.cache
def cpu_bf16_features() -> tuple[str, ...]:
    """The bf16 matrix instructions of this CPU ("amx_bf16", "avx512_bf16"); empty when it has none.

    The flags of /proc/cpuinfo on Linux, else torch's cpuinfo probes (AMX tiles stand for AMX-BF16).
    """
    names = ("amx_bf16", "avx512_bf16")
    try:
        flags = set(Path("/proc/cpuinfo").read_text().split())
        return tuple(name for name in names if name in flags)
    except OSError:
        probes = (getattr(torch.cpu, "_is_amx_tile_supported", None), getattr(torch.cpu, "_is_avx512_bf16_supported", None))
        return tuple(name for name, probe in zip(names, probes) if probe is not None and probe())


def resolve_precision(amp: str, device: torch.device | str) -> str:
    """The precision an `amp` setting runs at on `device`: "bf16", "fp16" or "fp32"."""
    if amp not in AMP_CHOICES:
        raise ValueError(f"amp must be one of {', '.join(AMP_CHOICES)}, got {amp!r}")
    device = torch.device(device)
    if amp == "auto":
        native = device.type == "cuda" or (device.type == "cpu" and bool(cpu_bf16_features()))
        return "bf16" if native else "fp32"
    return "fp32" if amp == "none" else amp


def autocast(precision: str, device: torch.device | str) -> contextlib.AbstractContextManager:
    """torch.autocast at a resolved precision; fp32 turns autocast off (also inside an enclosing one)."""
    if precision not in DTYPES:
        raise ValueError(f"precision must be one of {', '.join(DTYPES)}, got {precision!r}")
    dtype = DTYPES[precision]
    return torch.autocast(torch.device(device).type, dtype=dtype or torch.float32, enabled=dtype is not None)


def describe_device(device: torch.device | str) -> str:
    """The card's name on CUDA, else the CPU's bf16 instructions: what benchmarks print with their figures."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    return f"CPU (bf16 instructions: {', '.join(cpu_bf16_features()) or 'none'})"
