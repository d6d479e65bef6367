#!/usr/bin/env bash
# The GPU-machine runs behind docs/performance.md, one stage per device call (each < 10 min).
# Prerequisite: ../shared/device/README.md's wheel staging, with this checkout installed into
# /tmp/site; a DexGraspNet sample folder (dataset/, meshdata/) at $DGN for the real-data rows.
#   bash benchmarks/gpu.sh kernels|symopt|validate|sample
set -uo pipefail
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
OUT=${OUT:-/tmp/out}; DGN=${DGN:-.dgn}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee -a "$OUT/gpu.txt"
case "$1" in
  kernels)
    python -m pytest -q tests/test_energies.py tests/test_kernels.py -k cuda 2>&1 | tail -3
    python benchmarks/bench_kernels.py --device cuda 2>&1 | tee "$OUT/bench_kernels.txt" ;;
  symopt)
    python benchmarks/bench_symopt.py --device cuda cpu --dexgraspnet "$DGN/dataset" "$DGN/meshdata" \
      --objects 4 --sources 250 --cpu-sources 16 2>&1 | tee "$OUT/bench_symopt_dgn.txt"
    [ -n "${DEMO:-}" ] && python benchmarks/bench_symopt.py --device cuda --objects 3 --sources 200 2>&1 \
      | tee "$OUT/bench_symopt_demo.txt" ;;
  validate)
    python benchmarks/bench_validate.py --device cuda --worlds ${WORLDS:-576,2304,9216} 2>&1 | tee "$OUT/bench_validate.txt" ;;
  sample)
    python -m dhagrasp_warp.symopt --grasps "$DGN/dataset" --meshes "$DGN/meshdata" --trust-pickle --device cuda \
      --out /tmp/dgn_symopt --no-progress 2>&1 | tail -5 | tee "$OUT/symopt_sample.txt"
    python -c "import json; m=json.load(open('/tmp/dgn_symopt/manifest.json')); [print(o['code'], {k: o[k] for k in ('sources','sources_dropped','proposals','discarded','optimised','kept','mean_steps','seconds')}, o['mirror_plane']['axis']) for o in m['objects']]" | tee -a "$OUT/symopt_sample.txt"
    python -m dhagrasp_warp.validate /tmp/dgn_symopt --device cuda --out "$OUT/validate_sample" ${VALIDATE_ARGS:-} 2>&1 | tail -20 ;;
esac
