"""Blender (``bpy``) imports our BVH and GLB headless and poses them as we do (``tools/check_blender.py``).

Needs Blender as a Python module: ``pip install bpy`` in this environment, or the path of a Python that has
it in ``MVHMR_BLENDER_PYTHON`` (bpy is a 374 MB wheel, so CI leaves it out and this test skips).
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from interop_tracks import write_tracks

TOOL = Path(__file__).resolve().parents[1] / "tools" / "check_blender.py"


def _blender_python() -> str:
    if os.environ.get("MVHMR_BLENDER_PYTHON"):
        return os.environ["MVHMR_BLENDER_PYTHON"]
    if importlib.util.find_spec("bpy") is not None:
        return sys.executable
    pytest.skip(
        "bpy (Blender as a Python module) is not installed: pip install bpy, or set MVHMR_BLENDER_PYTHON"
    )


@pytest.mark.slow
def test_blender_reads_our_bvh_and_glb(tmp_path: Path, anny_body) -> None:
    python = _blender_python()
    write_tracks(tmp_path / "run", anny_body, frames=12, gap=(4, 7), shape_noise=0.05)
    proc = subprocess.run(
        [sys.executable, str(TOOL), str(tmp_path / "run"), "--blender-python", python],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["bvh_bones"] == result["glb8_bones"] == 1 + anny_body.num_body_joints
    assert result["bvh_frame_range"] == [1, 12]  # 9 rows and the 3 frames of the gap, filled
    assert max(result["bvh_joint_err_mm"]) < 1.0
    assert max(result["bvh_per_frame_lengths_vs_table_joints_mm"]) < 1.0
    assert max(result["glb8_vertex_err_mm_max"]) < 1.0
    assert max(result["glb4_vertex_err_mm_median"]) < 0.1
