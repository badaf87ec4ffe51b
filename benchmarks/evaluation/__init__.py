"""What the benchmarks and the tests share: scenes with exact ground truth and their measuring.

validation      DTU-style measures (Reference, measure), tables, ablation, silhouette check,
                the validation run over the Cycles scenes (numpy, scipy; backend venv)
suite_spec      the validation suite's kinds, seeds, sizes and dev/test split (pure Python)
suite_rigs      where the suite's cameras stand: rings, arcs, hemisphere, handheld, from inside (numpy)
suite_scoring   scoring weights and baselines on the suite, its result cache (backend venv)
error_picture   a scored scene's picture: points by error, the reference by recall (numpy, OpenCV)
rethreshold_sweep  τ × γ × N_v × fusion temperature from a scoring's result caches, no network (backend venv)
cycles_scenes   the Cycles validation scenes and their ground truth (bpy)
suite_scenes    the suite's scene builders (bpy)

Nothing is imported here, so the backend side never pulls in bpy.
"""
