"""The shipped SurfaceNet weights load by default and give the figure docs/MODEL_CARD.md
documents ("Test figure") on a small held-out set of generated cubes that the test makes."""
import pytest
import torch

from surfacenet_addon.runtime import choose_runtime
from surfacenet_addon.training.config import TrainConfig
from surfacenet_addon.training.samples import SampleConfig, augmented_views, cube_inputs, make_scene, sample_cube
from surfacenet_addon.training.train import VAL_SEED, prf, surface_counts, trivial_baselines, validate
from surfacenet_addon.weights import default_weights_path, load_weights

#: F at τ = 0.7 (1-voxel tolerance, 3 pairs fused) of the shipped weights on the cubes below,
#: as docs/MODEL_CARD.md states it. bf16 kernels differ slightly between CPUs, hence the slack.
DOCUMENTED_F = 0.715
TOLERANCE = 0.03
#: Validation-range seeds (never used for training), apart from the trainer's own.
SEED = VAL_SEED + 2 * 10**6


def held_out_cubes(n_scenes: int = 4, per_scene: int = 3):
    scfg = SampleConfig(n_pairs=3, image_sizes=((128, 128), (160, 120)))
    xs, labels, masks = [], [], []
    for i in range(n_scenes):
        rs = make_scene(SEED + i, scfg, "cpu")
        gen = torch.Generator().manual_seed(SEED + i)
        cubes = [c for c in (sample_cube(rs, scfg, gen) for _ in range(per_scene)) if c is not None]
        xs.append(cube_inputs(augmented_views(rs, scfg, gen), cubes, scfg, None))
        labels += [c.label[None] for c in cubes]
        masks += [c.mask[None] for c in cubes]
    return torch.cat(xs), torch.cat(labels), torch.cat(masks)


def test_shipped_weights_give_the_documented_figure():
    assert default_weights_path() is not None, "no SurfaceNet weights shipped in surfacenet_addon/weights/"
    torch.manual_seed(0)
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model, meta = load_weights(None)
        cfg = TrainConfig(tau=0.7)
        val = held_out_cubes()
        m = validate(model, val, cfg, choose_runtime("cpu", "auto"))
    finally:
        torch.set_num_threads(n)
    base = trivial_baselines(val, cfg)
    print(f"shipped weights (step {meta.get('step')}): F {m['val_f']:.4f} on {len(val[0])} cubes; all-surface F {base['all_surface']['f']:.4f}")
    assert m["val_f"] == pytest.approx(DOCUMENTED_F, abs=TOLERANCE)
    assert m["val_f"] > base["all_surface"]["f"] + 0.1
