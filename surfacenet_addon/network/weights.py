"""Saving and loading SurfaceNet weights (and training checkpoints).

A weights file is a `torch.save`d dict of tensors and plain values only, so it loads with
`torch.load(weights_only=True)`: {"format": "surfacenet-weights", "version": 1,
"config": {...}, "state_dict": {...}, "meta": {...}}. Shipped weights are fp16 to stay small;
they are cast back to fp32 on load.
"""
from __future__ import annotations

import os

import torch

from ..errors import WeightsError
from .surfacenet import SurfaceNet, SurfaceNetConfig

FORMAT = "surfacenet-weights"
VERSION = 1
SHIPPED_WEIGHTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "weights", "surfacenet.pt")


def save_weights(path: str, model: SurfaceNet, meta: dict | None = None, half: bool = True) -> None:
    state = {k: (v.half() if half and v.is_floating_point() else v).detach().cpu().clone() for k, v in model.state_dict().items()}
    blob = {"format": FORMAT, "version": VERSION, "config": model.config.to_dict(), "state_dict": state, "meta": meta or {}}
    tmp = path + ".tmp"
    torch.save(blob, tmp)
    os.replace(tmp, path)


def default_weights_path() -> str | None:
    return SHIPPED_WEIGHTS if os.path.exists(SHIPPED_WEIGHTS) else None


def read_weights_file(path: str, fmt: str, version: int, label: str, kind: str) -> dict:
    """The checked dict of a weights file (SurfaceNet's or the view pairs'): it exists, loads
    with weights_only, and has the expected format and version; else WeightsError. label
    names the file in messages ("weights", "view-pair weights"), kind what it should be
    ("a SurfaceNet weights file")."""
    if not os.path.exists(path):
        raise WeightsError(f"{label} file not found: {path}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many types for a damaged file
        raise WeightsError(f"{label} file {path} is corrupt or not {kind} ({type(e).__name__}: {e})") from None
    if not isinstance(blob, dict) or blob.get("format") != fmt:
        raise WeightsError(f"{path} is not {kind}")
    if blob.get("version") != version:
        raise WeightsError(f"{path} has {label} format version {blob.get('version')}, this build reads {version}")
    return blob


def load_weights(path: str | None, device="cpu") -> tuple[SurfaceNet, dict]:
    """Build the network a weights file describes and load it (eval mode).

    path None means the shipped weights. Raises WeightsError with a readable message for a
    missing, corrupt or mismatched file — never falls back to random weights.
    """
    if path is None:
        path = default_weights_path()
        if path is None:
            raise WeightsError(
                "no trained weights are shipped with this build; pass a weights file with --weights"
            )
    blob = read_weights_file(path, FORMAT, VERSION, "weights", "a SurfaceNet weights file")
    config = SurfaceNetConfig.from_dict(blob.get("config", {}))
    model = SurfaceNet(config)
    state = {k: v.float() if v.is_floating_point() else v for k, v in blob["state_dict"].items()}
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as e:
        first = str(e).splitlines()[0]
        raise WeightsError(f"weights in {path} do not fit the network (width {config.width}): {first}") from None
    model.to(device).eval()
    return model, dict(blob.get("meta", {}))
