#!/usr/bin/env bash
# In a container (or any install of docker/install.sh): CUDA where a GPU is present, then the short demo.
#   docker run --rm --gpus all --entrypoint /opt/mvhmr/smoke.sh mvhmr-logs:cuda
#   docker run --rm --entrypoint /opt/mvhmr/smoke.sh mvhmr-logs:cpu
# SMOKE_OUT: the demo's folder (default: a temporary one). Exit 0: all good.
set -euo pipefail
out="${SMOKE_OUT:-$(mktemp -d)}"
if command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi -L >/dev/null 2>&1; then
  python - <<'PY'
import torch

assert torch.cuda.is_available(), "a GPU is present (nvidia-smi) but torch.cuda.is_available() is False"
print(f"smoke: CUDA {torch.version.cuda}, {torch.cuda.get_device_name(0)}", flush=True)
PY
else
  echo "smoke: no GPU here; CPU only" >&2
fi
# the models are baked in: nothing may be fetched
python -c "from mvhmr_logs.detect.models import resolve_models_dir as r; print('smoke: models in', r(fetch_if_missing=False))"
mvhmr-logs demo "$out" --frames 2 --steps "${SMOKE_STEPS:-20}" --quiet
test -s "$out/demo.mvhmr/tracks.parquet"
echo "smoke: ok ($out)" >&2
