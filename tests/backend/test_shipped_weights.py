"""The shipped SurfaceNet weights load by default and give the figure docs/MODEL_CARD.md
documents ("Test figure") on a small held-out set of generated cubes that the test makes."""
import pytest
import torch

from surfacenet_addon.network.runtime import choose_runtime
from surfacenet_addon.training.config import TrainConfig
from surfacenet_addon.training.samples import SampleConfig
from surfacenet_addon.training.train import VAL_SEED, trivial_baselines, validate, validation_set
from surfacenet_addon.network.weights import default_weights_path, load_weights

#: F at τ = 0.7 (1-voxel tolerance, 3 pairs fused) of the shipped weights on the cubes below,
#: as docs/MODEL_CARD.md states it. bf16 kernels differ slightly between CPUs, hence the slack.
pytestmark = pytest.mark.slow  # the shipped network scored on held-out cubes

DOCUMENTED_F = 0.693  # the weights of 2026-12-18 (fine-tuned on Blender data, l5 distilled); before: 0.750
TOLERANCE = 0.03
#: Validation-range seeds (never used for training), apart from the trainer's own.
SEED = VAL_SEED + 2 * 10**6


def test_shipped_weights_give_the_documented_figure():
    assert default_weights_path() is not None, "no SurfaceNet weights shipped in surfacenet_addon/weights/"
    torch.manual_seed(0)
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model, meta = load_weights(None)
        cfg = TrainConfig(tau=0.7, val_cubes=12, val_pairs=3)
        cfg.sample = SampleConfig(image_sizes=((128, 128), (160, 120)))
        val = validation_set(cfg, "cpu", per_scene=3, first_seed=SEED)
        m = validate(model, val, cfg, choose_runtime("cpu", "auto"))
    finally:
        torch.set_num_threads(n)
    base = trivial_baselines(val, cfg)
    print(f"shipped weights (step {meta.get('step')}): F {m['val_f']:.4f} on {len(val[0])} cubes; all-surface F {base['all_surface']['f']:.4f}")
    assert m["val_f"] == pytest.approx(DOCUMENTED_F, abs=TOLERANCE)
    assert m["val_f"] > base["all_surface"]["f"] + 0.1
