"""Where torch runs and at what precision: ``--device auto|cpu|cuda`` and ``--precision auto|fp32|bf16``.

``auto`` precision asks torch, not the chip: bf16 autocast only where this process's CPU kernels do
bf16 natively (oneDNN reports bf16 support, torch's kernels run at AVX-512, and the processor has
AVX512-BF16 or AMX). A processor with AVX512-BF16 whose torch is capped at AVX2
(``ATEN_CPU_CAPABILITY=avx2``, ``ONEDNN_MAX_CPU_ISA=AVX2``) emulates bf16 and trains many times
slower than in fp32, so it gets fp32. On CUDA ``auto`` is fp32. ``auto`` device is CUDA where torch
sees one. Every checkpoint and sidecar records what was resolved (:func:`compute_record`).
"""
from __future__ import annotations

import contextlib
from typing import Any, ContextManager

from cnvae_suite.errors import CnvaeError

DEVICES = ("auto", "cpu", "cuda")
PRECISIONS = ("auto", "fp32", "bf16")


def resolve_device(device: str) -> str:
    """"cpu" or "cuda" for a --device value; a one-line CnvaeError for an unknown one or a CUDA torch cannot see."""
    if device not in DEVICES:
        raise CnvaeError(f"device {device!r} is unknown; allowed: {', '.join(DEVICES)}")
    import torch

    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        build = f"built for CUDA {torch.version.cuda}" if torch.version.cuda else "a CPU-only build"
        raise CnvaeError(f"device 'cuda' asked for, but torch {torch.__version__} ({build}) sees no CUDA device; "
                         "allowed here: auto, cpu")
    return device


def cpu_bf16_kernels() -> bool:
    """Whether torch's CPU kernels in this process run bf16 natively (see the module docstring)."""
    import torch

    try:
        onednn = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
        chip = bool(torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())
    except (AttributeError, RuntimeError):  # a torch without these probes: stay exact
        return False
    return onednn and chip and str(torch.backends.cpu.get_cpu_capability()).startswith("AVX512")


def resolve_precision(precision: str, device: str) -> str:
    """"fp32" or "bf16" for a --precision value on a resolved device ("cpu" or "cuda")."""
    if precision not in PRECISIONS:
        raise CnvaeError(f"precision {precision!r} is unknown; allowed: {', '.join(PRECISIONS)}")
    if precision != "auto":
        return precision
    return "bf16" if device == "cpu" and cpu_bf16_kernels() else "fp32"


def autocast(device: str, precision: str) -> ContextManager[Any]:
    """bf16 autocast on ``device`` for precision "bf16"; a null context for "fp32"."""
    if precision != "bf16":
        return contextlib.nullcontext()
    import torch

    return torch.autocast(device, dtype=torch.bfloat16)


def compute_record(device: str, precision: str) -> dict[str, Any]:
    """What a checkpoint or sidecar records of where torch ran: device, precision, kernels, GPU name."""
    import torch

    return {"device": device, "precision": precision, "torch_cpu_capability": str(torch.backends.cpu.get_cpu_capability()),
            "cuda_device": torch.cuda.get_device_name(0) if device == "cuda" else None}
