"""Device, precision and memory-format choices, made once per run and reported.

What a device runs natively decides the precision (`DeviceCapability.native`, best first):
- CPU: fp32 always; bf16 only with AMX-BF16 or AVX512-BF16. Elsewhere (AVX2 laptops and
  desktops, most users' machines) torch emulates bf16 tens of times slower than fp32, and
  oneDNN's bf16 conv3d refuses to run without AVX512BW/VL/DQ, so bf16 is refused there.
  fp16 is not offered on a CPU (torch's CPU fp16 convolutions are emulated too).
- CUDA: bf16 from compute capability 8.0 (Ampere), fp16 from 7.0 (tensor cores), fp32 always.
- Apple MPS: fp16, fp32.
`choose_runtime` takes the first native precision unless one is asked for, and refuses a
precision the device would only emulate. The report carries the choice and its reason.

On the CPU, bf16 autocast with channels_last_3d runs SurfaceNet about 6× faster than fp32 on
an AMX CPU; fp32 keeps torch's default layout for the plain (training) model, while the
inference form (`inference.optimise`) picks its own layout.
"""
from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass, field

import torch

from .cpu_features import cpu_flags, cpu_name, kernels, native_bf16
from ..errors import InputError

PRECISIONS = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}
PRECISION_NAMES = {v: k for k, v in PRECISIONS.items()}


@dataclass(frozen=True)
class DeviceCapability:
    """What one device runs natively."""

    device: str
    """torch device string: cpu, cuda:N or mps."""
    name: str
    """CPU model or GPU name."""
    kernels: str
    """The fastest instruction set or architecture in use (AMX, AVX512-BF16, AVX512, AVX2,
    baseline; sm_XY on CUDA; mps)."""
    native: tuple
    """Precisions that run at full speed, best first (names of PRECISIONS)."""
    why_not: dict = field(default_factory=dict)
    """{precision: why it is not native}, for the precisions left out of `native`."""


def cpu_capability(flags: frozenset | None = None, name: str | None = None) -> DeviceCapability:
    """The CPU's capability from its flags (the running machine's when left out)."""
    flags = cpu_flags() if flags is None else frozenset(flags)
    bf16 = native_bf16(flags)
    kernels_ = kernels(flags)
    why_not = {} if bf16 else {"bf16": f"emulated on this CPU ({kernels_}, no AMX or AVX512-BF16), tens of times slower than fp32"}
    why_not["fp16"] = "emulated on CPUs (it is for GPUs)"
    return DeviceCapability("cpu", cpu_name() if name is None else name, kernels_, ("bf16", "fp32") if bf16 else ("fp32",),
                            why_not)


def cuda_capability(index: int = 0) -> DeviceCapability:
    major, minor = torch.cuda.get_device_capability(index)
    native = (("bf16",) if major >= 8 else ()) + (("fp16",) if major >= 7 else ()) + ("fp32",)
    why_not = {}
    if major < 8:
        why_not["bf16"] = f"needs compute capability 8.0 (this GPU: {major}.{minor})"
    if major < 7:
        why_not["fp16"] = f"no tensor cores below compute capability 7.0 (this GPU: {major}.{minor})"
    return DeviceCapability(f"cuda:{index}", torch.cuda.get_device_name(index), f"sm_{major}{minor}", native, why_not)


def mps_available() -> bool:
    mps = getattr(torch.backends, "mps", None)
    return bool(mps is not None and mps.is_available())


def mps_capability() -> DeviceCapability:
    return DeviceCapability("mps", "Apple GPU", "mps", ("fp16", "fp32"), {"bf16": "not offered on MPS"})


def device_capability(device: str) -> DeviceCapability:
    """Capability of a resolved device string (cpu, cuda, cuda:N, mps)."""
    if device == "cpu":
        return cpu_capability()
    if device.startswith("cuda"):
        return cuda_capability(torch.device(device).index or 0)
    if device == "mps":
        return mps_capability()
    raise InputError(f"unknown device {device!r} (use auto, cpu, cuda, cuda:N or mps)")


@dataclass
class Runtime:
    """Where and how the network runs."""

    device: torch.device
    """The torch device."""
    dtype: torch.dtype
    """Autocast dtype (torch.float32 = no autocast)."""
    channels_last: bool
    """Use the channels_last_3d memory format."""
    capability: DeviceCapability | None = field(default=None, compare=False)
    """What the device runs natively (None when built by hand, as tests and bench do)."""
    reason: str = ""
    """Why this precision (for the report)."""

    @property
    def precision(self) -> str:
        return PRECISION_NAMES[self.dtype]

    def describe(self) -> dict:
        d = {"device": str(self.device), "precision": str(self.dtype).replace("torch.", ""),
             "channels_last_3d": self.channels_last}
        if self.capability is not None:
            d.update(device_name=self.capability.name, kernels=self.capability.kernels,
                     native_precisions=list(self.capability.native), not_native=dict(self.capability.why_not),
                     precision_reason=self.reason)
        return d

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


def resolve_device(device: str = "auto") -> str:
    """auto → cuda when torch sees a CUDA GPU, else mps when an Apple GPU is there, else cpu;
    an explicit device that this torch build cannot use is refused."""
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "mps" if mps_available() else "cpu"
    if device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise InputError(f"device {device!r} was asked for but this torch build sees no CUDA GPU (use auto or cpu)")
        index = torch.device(device).index or 0
        if index >= torch.cuda.device_count():
            raise InputError(f"device {device!r} was asked for but torch sees {torch.cuda.device_count()} CUDA GPU(s)")
        return device
    if device == "mps":
        if not mps_available():
            raise InputError("device 'mps' was asked for but this torch build sees no Apple GPU (use auto or cpu)")
        return device
    if device != "cpu":
        raise InputError(f"unknown device {device!r} (use auto, cpu, cuda, cuda:N or mps)")
    return device


def choose_runtime(device: str = "auto", precision: str = "auto", capability: DeviceCapability | None = None) -> Runtime:
    """device: auto | cpu | cuda | cuda:N | mps; precision: auto | fp32 | bf16 | fp16.
    capability: the device's, when the caller knows better than the running machine (tests)."""
    if precision != "auto" and precision not in PRECISIONS:
        raise InputError(f"unknown precision {precision!r} (use auto, fp32, bf16 or fp16)")
    dev = resolve_device(device)
    cap = capability or device_capability(dev)
    if precision == "auto":
        precision = cap.native[0]
        reason = f"auto: the best precision {cap.kernels} runs natively"
    elif precision in cap.native:
        reason = "asked for"
    else:
        why = cap.why_not.get(precision, "not native here")
        raise InputError(f"precision {precision} does not run natively on {dev} ({cap.name}): {why}. "
                         f"Use auto or one of: {', '.join(cap.native)}")
    dtype = PRECISIONS[precision]
    tdev = torch.device(dev)
    return Runtime(tdev, dtype, channels_last=(tdev.type != "cpu" or dtype != torch.float32), capability=cap, reason=reason)


def set_threads(n: int | None = None) -> int:
    """Use all cores for intra-op parallelism (one process, big convolutions)."""
    n = n or int(os.environ.get("SURFACENET_THREADS", 0)) or os.cpu_count() or 1
    torch.set_num_threads(n)
    return n

