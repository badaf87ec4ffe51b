"""What is read and written: images (images) and their headers (image_headers, which Blender
imports too), dataset readers (datasets/), PLY files, the result cache, the candidate spool,
output paths and cache folders."""
