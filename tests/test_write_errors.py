"""No hang on write errors: every writer fails with one line naming the path and the OS error.

The writers run in a child process under a file-size limit (``RLIMIT_FSIZE``, what ``ulimit -f``
sets; Python ignores ``SIGXFSZ``, so a write past it fails with ``EFBIG``, as on a full disk). The
watchdog test runs a whole ``process`` that way and asserts it exits within a bound: Rerun's own
file sink logged "File too large" and then waited forever in its flush.
"""

from __future__ import annotations

import json
import resource
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

WATCHDOG_S = 300  # far above a tiny run's minute on 2 busy cores; the hang it guards was unbounded


def _limited(limit_bytes: int):
    def preexec() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)

    return preexec


CHILD = textwrap.dedent('''
    import json, sys
    from collections import Counter
    from pathlib import Path
    import numpy as np
    import pyarrow as pa
    from mvhmr_logs.errors import OutputError
    from mvhmr_logs.export.chunked import ChunkRecord, ChunkedParquetFile
    from mvhmr_logs.export.rrd import FrameVisual, RrdWriter
    from mvhmr_logs.export.runinfo import RunStats, write_run_json
    from mvhmr_logs.types import CameraModel

    out = Path(sys.argv[1])
    results = {}

    def attempt(name, fn):
        try:
            fn()
            results[name] = "written"
        except OutputError as exc:
            results[name] = str(exc)

    def rrd():
        cam = CameraModel("cam01", 640, 480, np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]))
        w = RrdWriter(out / "rrd", cameras={"cam01": cam}, joint_names=["nose"], faces=None,
                      images="full", recording_id="t")
        w.write_header()
        w.begin_chunk(0)
        rng = np.random.default_rng(0)
        for f in range(4):
            w.log_frame(FrameVisual(f, 10**18 + f, images={"cam01": rng.integers(0, 255, (480, 640, 3),
                                                                                   dtype=np.uint8)}))
        w.end_chunk()

    def parquet():
        f = ChunkedParquetFile(out / "tracks.parquet", {"config": "{}"})
        table = pa.table({"x": np.random.default_rng(1).normal(size=20000)})
        f.write_chunk(ChunkRecord(0, 0, 0, {}), table)

    def run_json():
        (out / "input.mcap").write_bytes(b"")
        write_run_json(out / "run.json", config={"pad": "x" * 200_000}, input_path=out / "input.mcap",
                       stats=RunStats(), status="running")

    for name, fn in (("rrd", rrd), ("parquet", parquet), ("run.json", run_json)):
        attempt(name, fn)
    print(json.dumps(results))
''')


def test_every_writer_fails_in_one_line_under_a_file_size_limit(tmp_path: Path) -> None:
    t0 = time.monotonic()
    done = subprocess.run([sys.executable, "-c", CHILD, str(tmp_path)], capture_output=True, text=True,
                          timeout=120, preexec_fn=_limited(120_000), check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    results = json.loads(done.stdout.strip().splitlines()[-1])
    expected = {"rrd": "run.parts/chunk-000000000.rrd.tmp", "parquet": "tracks.parts/chunk-000000000",
                "run.json": "run.json.tmp"}
    for name, path in expected.items():
        message = results[name]
        assert message.startswith("cannot write ") and path in message, (name, message)
        assert "File too large" in message and "\n" not in message, message
    assert not list((tmp_path / "rrd" / "run.parts").glob("*.tmp")), "the half-written part is removed"
    assert (tmp_path / "rrd" / "run.parts" / "header.rrd").is_file()  # what was finished stays
    assert time.monotonic() - t0 < 120


@pytest.fixture(scope="module")
def tiny_scene(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from pipeline_scene import write_scene

    from mvhmr_logs.body import load_body_model

    path = tmp_path_factory.mktemp("scene") / "scene.mcap"
    write_scene(path, load_body_model("anny"), frames=2)
    return path


@pytest.mark.slow
def test_process_under_ulimit_f_exits_with_one_line_error(tiny_scene: Path, tmp_path: Path) -> None:
    """The watchdog: ``process`` under a 100 kB file-size limit ends (exit 2, one line), no hang."""
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "mvhmr_logs.cli", "process", str(tiny_scene), "-o", str(out),
           "--detector", "log", "--steps", "1", "--device", "cpu", "--quiet"]
    t0 = time.monotonic()
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=WATCHDOG_S,
                              preexec_fn=_limited(100_000), check=False)
    except subprocess.TimeoutExpired:
        pytest.fail(f"process did not exit within {WATCHDOG_S} s under a file-size limit (hang)")
    assert done.returncode == 2, done.stderr[-2000:]
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("error: cannot write ") and "File too large" in last, done.stderr[-2000:]
    assert str(out) in last
    assert time.monotonic() - t0 < WATCHDOG_S
