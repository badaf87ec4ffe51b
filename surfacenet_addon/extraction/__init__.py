"""From fused probabilities to points: fusion over views, ray pooling, the adaptive
threshold, sub-voxel refinement, surface extraction and the optional mesh. numpy only."""
