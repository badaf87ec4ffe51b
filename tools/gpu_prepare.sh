#!/bin/bash
# Here, before a GPU sitting: gather what tools/gpu_session.sh needs into .gpu_carry/ (kept out
# of git through .git/info/exclude), about 33 MB: DTU scan 9 (JPEGs, calibration, observation mask) and the
# training run's last checkpoint. Then, with the device tool:
#   run(command="bash tools/gpu_session.sh", carry=[".gpu_carry"], timeout_s=590)
# and afterwards, here (FILES_AT: where the tool put the files from $OUT):
#   .venv-backend/bin/python benchmarks/select_checkpoint.py FILES_AT/surfacenet_gpu.pt \
#       surfacenet_addon/weights/surfacenet.pt --cubes 192
# bench.txt's last line and dtu_report.json hold the GPU figures for docs/BENCHMARKS.md.
set -e
cd "$(dirname "$0")/.."
grep -qx '/.gpu_carry/' .git/info/exclude 2>/dev/null || echo '/.gpu_carry/' >> .git/info/exclude
rm -rf .gpu_carry && mkdir -p .gpu_carry/dtu_scan9 .gpu_carry/run
cp -r ../shared/data/dtu_scan9/Calibration ../shared/data/dtu_scan9/images_jpg ../shared/data/dtu_scan9/ObsMask .gpu_carry/dtu_scan9/
cp ../shared/data/dtu_scan9/SOURCE.txt .gpu_carry/dtu_scan9/ 2>/dev/null || true
cp runs/main/last.pt .gpu_carry/run/last.pt
du -sh .gpu_carry
