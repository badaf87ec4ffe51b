"""Training SurfaceNet on scenes the project generates itself.

scene_generator: random SDF scenes and camera rigs; renderer: vectorised torch sphere tracer;
samples: cubes, labels, visibility-aware view pairs and CVC inputs; config: TrainConfig;
train: the loop, validation, checkpoints and the `train` CLI entry (`train.main(argv)`).
synthetic_scene: held-out generated scenes written as jobs (tests, calibration, benchmarks);
view_pairs_training: e, r and the rejection model; rejection_fit: that model's fit and labels.
blender_samples: cubes from datagen/'s Blender scenes; distill_l5: a slimmer l5 distilled from
a trained network's own.
"""
