#!/usr/bin/env bash
# Every install step of the images, in one place: the Dockerfiles run it, and tests/test_docker_install.py
# runs it in a fresh virtual environment (CI exercises what the image does, with no Docker daemon).
#
#   docker/install.sh [cpu|cuda]        (default cpu)
#
# Environment (all optional):
#   MVHMR_MODELS_DIR    where the BlazePose files go (default /opt/mvhmr/models)
#   ANNY_CACHE_DIR      where Anny's model data is built (default /opt/mvhmr/anny-cache)
#   MVHMR_EXTRAS        the project's extras to install (default: distributed)
#   TORCH_VERSION       default 2.13.0
#   TORCH_INDEX         the wheel index torch comes from (default download.pytorch.org's whl/cpu, or
#                       whl/cu128 for cuda); pip's own settings (PIP_FIND_LINKS, ...) apply as usual
#   MVHMR_NO_DEPS=1     install the project itself only (pip --no-deps): for a venv that already has
#                       the dependencies (the test's, made with --system-site-packages)
#   MVHMR_MODELS_FROM   a folder that already holds the two BlazePose files: copied and verified
#                       instead of fetched (machines without a package index)
set -euo pipefail
flavour="${1:-cpu}"
here="$(cd "$(dirname "$0")" && pwd)"
project="$(dirname "$here")"
models_dir="${MVHMR_MODELS_DIR:-/opt/mvhmr/models}"
anny_cache="${ANNY_CACHE_DIR:-/opt/mvhmr/anny-cache}"
extras="${MVHMR_EXTRAS-distributed}"
torch_version="${TORCH_VERSION:-2.13.0}"
pip=(python -m pip install --no-cache-dir --disable-pip-version-check -q)

say() { echo "install.sh: $*" >&2; }

if [ "${MVHMR_NO_DEPS:-0}" = 1 ]; then
  say "the project only (--no-deps), torch as found: $(python -c 'import torch; print(torch.__version__)')"
  isolation=()  # build the project's wheel with the setuptools found, if any (no index needed)
  python -c "import setuptools" 2>/dev/null && isolation=(--no-build-isolation)
  "${pip[@]}" --no-deps "${isolation[@]}" "$project"
else
  case "$flavour" in
    cpu) "${pip[@]}" "torch==${torch_version}" --index-url "${TORCH_INDEX:-https://download.pytorch.org/whl/cpu}" ;;
    cuda) "${pip[@]}" "torch==${torch_version}" --index-url "${TORCH_INDEX:-https://download.pytorch.org/whl/cu128}" ;;
    *) say "flavour must be cpu or cuda, not '$flavour'"; exit 2 ;;
  esac
  spec="$project"
  [ -n "$extras" ] && spec="$project[$extras]"
  "${pip[@]}" -c "$here/constraints.txt" "$spec"
fi

# The embedded models, baked in so that the container runs with no network. From a neutral folder:
# a checkout in the working folder would be imported instead of what was installed.
models_dir="$(realpath -m "$models_dir")"; anny_cache="$(realpath -m "$anny_cache")"
[ -n "${MVHMR_MODELS_FROM:-}" ] && MVHMR_MODELS_FROM="$(realpath -m "$MVHMR_MODELS_FROM")"
cd "${TMPDIR:-/tmp}"
mkdir -p "$models_dir" "$anny_cache"
if [ -n "${MVHMR_MODELS_FROM:-}" ]; then
  say "BlazePose files copied from $MVHMR_MODELS_FROM"
  cp "$MVHMR_MODELS_FROM"/pose_detection.tflite "$MVHMR_MODELS_FROM"/pose_landmark_full.tflite "$models_dir"/
else
  mvhmr-logs models fetch --models-dir "$models_dir" >/dev/null
fi
# verify the sha256 of both files, and build Anny's cache (about a minute the first time)
MVHMR_MODELS_DIR="$models_dir" ANNY_CACHE_DIR="$anny_cache" python - <<'PY'
from mvhmr_logs.body import load_body_model
from mvhmr_logs.detect.models import model_paths

paths = model_paths(None)
body = load_body_model("anny")
print(f"install.sh: models verified ({', '.join(p.name for p in paths.values())}); "
      f"Anny: {body.num_vertices} vertices", flush=True)
PY
command -v rerun >/dev/null || { say "the rerun CLI is not on PATH"; exit 1; }
say "done: mvhmr-logs $(python -c "import mvhmr_logs; print(mvhmr_logs.__version__)"), models in $models_dir, Anny cache in $anny_cache"
