#!/usr/bin/env bash
# The PIN backend's GPU check (issue 12): frames/s at 424x240 and 640x480 and ATE (PIN vs the
# fast backend) on the simulated Dracaena climb. Run it once on a CUDA machine, from anywhere:
#
#   bench/gpu_pin.sh                         # 60 timed frames per resolution, every pixel
#   bench/gpu_pin.sh --frames 30 --json      # shorter, JSON rows
#   bench/gpu_pin.sh --frames 5 --allow-cpu --resolutions 424x240 --stride 2   # CPU dry run
#
# Arguments go to `python -m services.slam.pin.gpu_check` (see its --help). It prints the GPU
# (nvidia-smi) and torch's view of it first; without CUDA it exits 2 unless --allow-cpu.
# Needs the repository's environment (torch with CUDA, scikit-image); PYTHON overrides the
# interpreter (default: .venv/bin/python, else python3). Takes ~2-4 min on one GPU.
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-.venv/bin/python}"
[ -x "$PY" ] || PY=python3
if command -v nvidia-smi >/dev/null 2>&1; then
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || true
else
  echo "nvidia-smi: not found"
fi
"$PY" -c "import torch; print('torch', torch.__version__, '| cuda available:', torch.cuda.is_available())"
exec "$PY" -m services.slam.pin.gpu_check "$@"
