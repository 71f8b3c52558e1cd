"""A seeded subset of the ingest fuzzer (tools/fuzz_ingest.py): no mutant crashes or hangs the ingest."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

TOOL = Path(__file__).resolve().parents[1] / "tools" / "fuzz_ingest.py"


def _tool():
    spec = importlib.util.spec_from_file_location("fuzz_ingest", TOOL)
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    return module


def test_mutations_are_seeded_and_change_the_file(tmp_path: Path) -> None:
    fuzz = _tool()
    base = fuzz.write_bases(tmp_path)[0]
    kinds = set()
    for seed in range(60):
        kind, a = fuzz.mutate(base, np.random.default_rng(seed))
        _, b = fuzz.mutate(base, np.random.default_rng(seed))
        assert a == b and a != base, kind
        kinds.add(kind)
    assert kinds == set(fuzz.MUTATIONS)


def test_200_mutants_no_crash_no_hang() -> None:
    counts = _tool().fuzz(200, seed=0, timeout_s=10.0, say=lambda line: None)
    assert counts["mutants"] == 200
    assert counts["crashes"] == 0 and counts["hangs"] == 0, counts
    assert counts["accepted"] > 0 and counts["refused"] > 0  # both outcomes exercised


def test_a_damaged_ros2_schema_is_one_line(tmp_path: Path) -> None:
    """Fuzz seeds 184 and 188 (a bit flip in a ROS 2 schema, base 2 of the first six bases) raised the
    schema parser's ValueError; they are now one line naming the topic."""
    import pytest

    from mvhmr_logs.errors import InputError

    fuzz = _tool()
    bases = fuzz.write_bases(tmp_path)
    for seed, topic in ((184, "/cam02/camera_info"), (188, "/cam01/image_raw/compressed")):
        rng = np.random.default_rng(seed)
        assert int(rng.integers(6)) == 2
        kind, data = fuzz.mutate(bases[2], rng)
        path = tmp_path / f"seed{seed}.mcap"
        path.write_bytes(data)
        with pytest.raises(InputError, match=f"corrupt message or schema on {topic} .*ValueError") as err:
            fuzz.read_all(path)
        assert kind == "bitflip" and "\n" not in str(err.value)
