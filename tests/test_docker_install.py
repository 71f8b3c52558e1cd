"""docker/install.sh, the images' one install script, run in a fresh virtual environment (CI has no
Docker daemon), then docker/smoke.sh in that environment.

What it proves: the script installs the project (a wheel built from this tree, not the editable
checkout) with its console scripts, puts the BlazePose files where ``MVHMR_MODELS_DIR`` says and
verifies them, builds or finds Anny's cache under ``ANNY_CACHE_DIR``, finds the ``rerun`` CLI, and
the installed tool then runs the short demo with no model fetched. What it does not: the
dependencies' versions (``MVHMR_NO_DEPS=1``: the venv sees this environment's packages, so no wheel
is downloaded) and torch's CPU or CUDA index; those steps run only in an image build.
"""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_install_script_leaves_a_working_install(tmp_path) -> None:
    from mvhmr_logs.detect.models import BLAZEPOSE_FILES, default_cache_dir

    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    bin_dir = env_dir / "bin"
    ask = "import sysconfig; print(sysconfig.get_path('purelib'))"
    purelib = subprocess.run([bin_dir / "python", "-c", ask], capture_output=True, text=True, check=True)
    purelib = purelib.stdout.strip()
    # the dependencies: this environment's packages (a path line; its editable finder is not run)
    Path(purelib, "test-deps.pth").write_text(sysconfig.get_path("purelib") + "\n")
    env = {**os.environ, "MVHMR_NO_DEPS": "1", "MVHMR_MODELS_DIR": str(tmp_path / "models"),
           "PATH": f"{bin_dir}{os.pathsep}{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
           "PYTHONNOUSERSITE": "1", "VIRTUAL_ENV": str(env_dir)}
    env.pop("PYTHONPATH", None)
    cached = default_cache_dir()
    if all((cached / m.filename).is_file() for m in BLAZEPOSE_FILES):
        env["MVHMR_MODELS_FROM"] = str(cached)  # else install.sh fetches them (pip download)
    env.setdefault("ANNY_CACHE_DIR", str(Path.home() / ".cache" / "anny"))  # anny's own default
    # the venv has no pip of its own: install.sh's "python -m pip" finds this environment's
    done = subprocess.run([REPO / "docker" / "install.sh", "cpu"], env=env, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "models verified" in done.stdout and "install.sh: done" in done.stderr
    baked = sorted(p.name for p in (tmp_path / "models").iterdir())
    assert baked == sorted(m.filename for m in BLAZEPOSE_FILES)
    where = subprocess.run([bin_dir / "python", "-c", "import mvhmr_logs; print(mvhmr_logs.__file__)"],
                           env=env, capture_output=True, text=True, check=True, cwd=tmp_path).stdout
    assert where.startswith(purelib), where  # the installed copy, not this checkout
    assert (bin_dir / "mvhmr-logs").is_file()
    smoke = subprocess.run([REPO / "docker" / "smoke.sh"], capture_output=True, text=True, timeout=600,
                           cwd=tmp_path,
                           env={**env, "SMOKE_OUT": str(tmp_path / "demo"), "SMOKE_STEPS": "5"})
    assert smoke.returncode == 0, smoke.stderr[-3000:]
    assert "smoke: ok" in smoke.stderr and (tmp_path / "demo" / "demo.mvhmr" / "tracks.parquet").is_file()
