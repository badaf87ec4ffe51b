"""The learned surface: colored voxel cubes, SurfaceNet, the fused inference over view pairs,
its weights, the runtime (device, precision), the network frame and the cube batches."""
