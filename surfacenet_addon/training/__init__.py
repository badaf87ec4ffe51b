"""Training SurfaceNet on scenes the project generates itself.

scene_generator: random SDF scenes and camera rigs; renderer: vectorised torch sphere tracer;
samples: cubes, labels, visibility-aware view pairs and CVC inputs; config: TrainConfig;
train: the loop, validation, checkpoints and the `train` CLI entry (`train.main(argv)`).
"""
