"""Where things are: cameras (OpenCV convention), the voxel grid and its cubes, and the
footprint of a run (how much memory and disk the grid will take). numpy only."""
