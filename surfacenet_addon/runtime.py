"""Device, precision and memory-format choices, made once per run and reported.

On CPUs with AMX (or AVX512-BF16), bf16 autocast with channels_last_3d runs SurfaceNet about
6× faster than fp32; elsewhere bf16 is emulated and slower, so fp32 is used. On CUDA, fp16
autocast on pre-Ampere cards and bf16 on Ampere and later.
"""
from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass

import torch

from .errors import InputError


@dataclass
class Runtime:
    """Where and how the network runs."""

    device: torch.device
    """The torch device."""
    dtype: torch.dtype
    """Autocast dtype (torch.float32 = no autocast)."""
    channels_last: bool
    """Use the channels_last_3d memory format."""

    def describe(self) -> dict:
        return {"device": str(self.device), "precision": str(self.dtype).replace("torch.", ""), "channels_last_3d": self.channels_last}

    def autocast(self):
        if self.dtype == torch.float32:
            return contextlib.nullcontext()
        return torch.autocast(self.device.type, dtype=self.dtype)

    def prepare_model(self, model):
        model = model.to(self.device)
        if self.channels_last:
            model = model.to(memory_format=torch.channels_last_3d)
        return model

    def prepare_input(self, x):
        x = x.to(self.device, non_blocking=True)
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last_3d)
        return x


def cpu_has_fast_bf16() -> bool:
    try:
        with open("/proc/cpuinfo") as f:
            flags = f.read()
    except OSError:
        return False
    return "amx_bf16" in flags or "avx512_bf16" in flags


def choose_runtime(device: str = "auto", precision: str = "auto") -> Runtime:
    """device: auto | cpu | cuda | cuda:N; precision: auto | fp32 | bf16 | fp16."""
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise InputError("device 'cuda' was asked for but this torch build sees no CUDA GPU")
    if device != "cpu" and not device.startswith("cuda"):
        raise InputError(f"unknown device {device!r} (use auto, cpu or cuda)")
    dev = torch.device(device)
    if precision == "auto":
        if dev.type == "cuda":
            precision = "bf16" if torch.cuda.is_bf16_supported() else "fp16"
        else:
            precision = "bf16" if cpu_has_fast_bf16() else "fp32"
    dtype = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}[precision]
    return Runtime(dev, dtype, channels_last=(dev.type == "cuda" or dtype != torch.float32))


def set_threads(n: int | None = None) -> int:
    """Use all cores for intra-op parallelism (one process, big convolutions)."""
    n = n or int(os.environ.get("SURFACENET_THREADS", 0)) or os.cpu_count() or 1
    torch.set_num_threads(n)
    return n
