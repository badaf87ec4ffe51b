#!/bin/bash
# Here, before a GPU sitting: gather what tools/gpu_session.sh needs into .gpu_carry/ (kept out
# of git through .git/info/exclude), under the device tool's 64 MiB: DTU scan 9 (JPEGs,
# calibration, observation mask, about 7 MB) and as many Blender training scenes of
# runs/blender_data as fit in BLENDER_MB (default 40; none when the folder is missing: the run
# then trains on the torch renderer alone). The network to start from is the shipped file,
# which travels with the working tree. Then, with the device tool:
#   run(command="bash tools/gpu_session.sh", carry=[".gpu_carry"], timeout_s=590)
# and afterwards, here (FILES_AT: where the tool put the files from $OUT):
#   .venv-backend/bin/python benchmarks/suite_score.py --weights FILES_AT/surfacenet_gpu.pt \
#       --out runs/suite_scores/gpu --split dev --no-shipped --threads 2 --sweep
# bench.txt's last line and dtu_report.json hold the GPU figures for docs/BENCHMARKS.md.
set -e
cd "$(dirname "$0")/.."
BLENDER_MB=${BLENDER_MB:-40}
grep -qx '/.gpu_carry/' .git/info/exclude 2>/dev/null || echo '/.gpu_carry/' >> .git/info/exclude
rm -rf .gpu_carry && mkdir -p .gpu_carry/dtu_scan9 .gpu_carry/blender_data
cp -r ../shared/data/dtu_scan9/Calibration ../shared/data/dtu_scan9/images_jpg ../shared/data/dtu_scan9/ObsMask .gpu_carry/dtu_scan9/
cp ../shared/data/dtu_scan9/SOURCE.txt .gpu_carry/dtu_scan9/ 2>/dev/null || true
if [ -d runs/blender_data ]; then
  used=0
  for d in runs/blender_data/scene_*/; do
    [ -f "$d/meta.json" ] || continue
    kb=$(du -sk "$d" | cut -f1)
    [ $(( (used + kb) / 1024 )) -lt "$BLENDER_MB" ] || break
    cp -r "$d" .gpu_carry/blender_data/ && used=$((used + kb))
  done
fi
echo "$(ls .gpu_carry/blender_data | wc -l) Blender scenes"
du -sh .gpu_carry
