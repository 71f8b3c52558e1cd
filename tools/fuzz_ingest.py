"""Fuzz the ingest: seeded mutants of small recordings through open_recording + iterate + decode.

    python tools/fuzz_ingest.py [--mutants 1000] [--seed 0] [--timeout-s 10] [--keep DIR]

Bases are written by the project's own writers: a few frames of two cameras in each flavour of
``ingest/sample.py`` (Foxglove protobuf, ROS 2 CDR, ROS 1) with JPEG and with raw images in zstd
chunks, and a Foxglove one in lz4 chunks; small chunks, so that a file holds several. Each mutant
is one seeded mutation of one base:
bit flips, a truncation, inserted or zeroed bytes, a chunk swapped, dropped or duplicated, the
header or the summary section damaged. It runs in a forked child with a time limit: open the
recording, read its summary, iterate its frame sets decoding every image, read its annotations.

Outcomes: ``accepted`` (read to the end; bad images may have been refused one by one, as
``process`` drops such views), ``refused`` (a one-line user error, ``MvhmrError``), ``crashes``
(any other exception: a library error leaking through), ``hangs`` (past the time limit). The first
crashing seeds are printed with their error; ``--keep`` writes those mutants out. The last line
printed is one JSON object ``{"mutants", "accepted", "refused", "crashes", "hangs"}``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import signal
import struct
import sys
import tempfile
import time
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from mvhmr_logs.errors import InputError, MvhmrError  # noqa: E402
from mvhmr_logs.ingest import IngestOptions, open_recording  # noqa: E402
from mvhmr_logs.ingest.sample import FLAVOURS, ring_cameras, write_sample_recording  # noqa: E402

MAGIC = b"\x89MCAP0\r\n"
OP_CHUNK, OP_FOOTER = 0x06, 0x02
MUTATIONS = ("bitflip", "truncate", "insert", "zero", "chunk_swap", "chunk_drop", "chunk_dup", "header",
             "summary")
EXIT_ACCEPTED, EXIT_REFUSED, EXIT_CRASH = 0, 3, 4
OUTCOMES = ("accepted", "refused", "crashes", "hangs")


def write_bases(folder: Path) -> list[bytes]:
    """The mutation bases: each flavour with JPEG and with raw images (zstd chunks), and a Foxglove
    one with lz4 chunks (a few kB each)."""
    bases = []
    cams = ring_cameras(2, width=16, height=12)
    for i, flavour in enumerate(FLAVOURS):
        for image in ("jpeg", "rgb8"):
            path = folder / f"base-{flavour}-{image}.mcap"
            write_sample_recording(path, flavour=flavour, cameras=cams, n_frames=4, image=image,
                                   chunk_size=1024, seed=i)
            bases.append(path.read_bytes())
    bases.append(_lz4_base(folder / "base-foxglove-lz4.mcap", cams))
    return bases


def _lz4_base(path: Path, cams) -> bytes:
    """A Foxglove base with lz4 chunks (the sample writer's are zstd)."""
    from mvhmr_logs.ingest.sample import sample_image
    from mvhmr_logs.ingest.writer import FoxgloveMcapWriter

    t0 = 1_700_000_000_000_000_000
    with FoxgloveMcapWriter(path, chunk_size=1024, compression="lz4") as w:
        w.write_camera_extrinsics(cams, t0 - 5_000_000)
        for f in range(4):
            for i, cam in enumerate(cams):
                t = t0 + f * 33_333_333
                w.write_calibration(cam, t)
                w.write_image(cam.name, sample_image(i, f, cam.width, cam.height), t)
    return path.read_bytes()


def _records(data: bytes) -> list[tuple[int, int, int]]:
    """(offset, opcode, total length) of the records after the magic, as far as they parse."""
    out, pos = [], len(MAGIC)
    while pos + 9 <= len(data):
        op = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        end = pos + 9 + length
        if end > len(data):
            break
        out.append((pos, op, end - pos))
        pos = end
        if op == OP_FOOTER:
            break
    return out


def mutate(data: bytes, rng: np.random.Generator) -> tuple[str, bytes]:
    """One seeded mutation of ``data``: (its name, the mutant)."""
    kind = MUTATIONS[int(rng.integers(len(MUTATIONS)))]
    b = bytearray(data)
    n = len(b)
    if kind == "bitflip":
        for _ in range(int(rng.integers(1, 9))):
            pos = int(rng.integers(n))
            b[pos] ^= 1 << int(rng.integers(8))
    elif kind == "truncate":
        del b[int(rng.integers(1, n)):]
    elif kind == "insert":
        pos = int(rng.integers(n))
        b[pos:pos] = rng.integers(0, 256, int(rng.integers(1, 17)), dtype=np.uint8).tobytes()
    elif kind == "zero":
        pos = int(rng.integers(n))
        end = min(n, pos + int(rng.integers(1, 257)))
        b[pos:end] = bytes(end - pos)
    elif kind.startswith("chunk"):
        chunks = [(o, ln) for o, op, ln in _records(data) if op == OP_CHUNK]
        if len(chunks) < 2:
            return mutate(data, rng)
        i, j = (int(v) for v in rng.choice(len(chunks), 2, replace=False))
        (oi, li), (oj, lj) = sorted([chunks[i], chunks[j]])
        a, c = bytes(b[oi : oi + li]), bytes(b[oj : oj + lj])
        if kind == "chunk_swap":
            b = b[:oi] + c + b[oi + li : oj] + a + b[oj + lj :]
        elif kind == "chunk_drop":
            del b[oi : oi + li]
        else:
            b[oj + lj : oj + lj] = a
    elif kind == "header":
        for _ in range(int(rng.integers(1, 4))):
            pos = int(rng.integers(0, min(n, 64)))
            b[pos] = int(rng.integers(256))
    elif kind == "summary":
        footer = n - len(MAGIC) - 29  # footer: opcode, length, summary start, summary offset start, crc
        start = struct.unpack_from("<Q", data, footer + 9)[0] if footer > 0 else 0
        lo = start if 0 < start < footer else max(0, n - 512)
        for _ in range(int(rng.integers(1, 9))):
            pos = int(rng.integers(lo, n))
            b[pos] = int(rng.integers(256))
    return kind, bytes(b)


def read_all(path: Path) -> None:
    """What ``process`` and ``inspect`` ask of the ingest, for one file."""
    rec = open_recording(path, IngestOptions(min_views=1))
    rec.summary()
    for fs in rec.iter_framesets():
        for image in fs.images.values():
            with contextlib.suppress(InputError):  # a bad image costs its view (process drops it)
                image.decode()
    for _ in rec.iter_annotations():
        pass


def run_child(path: Path, timeout_s: float) -> tuple[str, str]:
    """Run :func:`read_all` in a forked child; (outcome, detail). The child's own interval timer
    kills it (SIGALRM, default action: no Python code needs to run) at the time limit."""
    rfd, wfd = os.pipe()
    pid = os.fork()
    if pid == 0:  # child
        os.close(rfd)
        code, detail = EXIT_ACCEPTED, ""
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)
            os.dup2(devnull, 2)  # the decoder libraries print what they cannot parse
            signal.signal(signal.SIGALRM, signal.SIG_DFL)
            signal.setitimer(signal.ITIMER_REAL, timeout_s)
            resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))
            read_all(path)
        except MvhmrError as error:
            code, detail = EXIT_REFUSED, str(error)
        except BaseException as error:  # noqa: BLE001 - what the fuzzer is for
            code = EXIT_CRASH
            where = " | ".join(f"{Path(f.filename).name}:{f.lineno}"
                               for f in traceback.extract_tb(error.__traceback__)[-6:])
            detail = f"{type(error).__module__}.{type(error).__name__}: {str(error)[:300]} @ {where}"
        os.write(wfd, detail.encode(errors="replace")[:4000])
        os.close(wfd)
        os._exit(code)
    os.close(wfd)
    chunks = []
    while True:
        part = os.read(rfd, 4096)
        if not part:
            break
        chunks.append(part)
    os.close(rfd)
    _, status = os.waitpid(pid, 0)
    detail = b"".join(chunks).decode(errors="replace")
    if os.WIFSIGNALED(status):
        if os.WTERMSIG(status) == signal.SIGALRM:
            return "hangs", f"no result in {timeout_s:g} s"
        return "crashes", f"killed by signal {os.WTERMSIG(status)}"
    code = os.WEXITSTATUS(status)
    outcome = {EXIT_ACCEPTED: "accepted", EXIT_REFUSED: "refused"}.get(code, "crashes")
    return outcome, detail or (f"exit {code}" if outcome == "crashes" else "")


def fuzz(mutants: int, seed: int = 0, timeout_s: float = 10.0, keep: Path | None = None,
         show: int = 10, say=print) -> dict[str, int]:
    """Run ``mutants`` mutants (seeds ``seed`` .. ``seed + mutants - 1``); returns the counts."""
    counts = {"mutants": 0, "accepted": 0, "refused": 0, "crashes": 0, "hangs": 0}
    by_kind: dict[str, dict[str, int]] = {}
    first_bad: list[str] = []
    with tempfile.TemporaryDirectory(prefix="fuzz-ingest-") as tmp:
        folder = Path(tmp)
        bases = write_bases(folder)
        path = folder / "mutant.mcap"
        for s in range(seed, seed + mutants):
            rng = np.random.default_rng(s)
            base = int(rng.integers(len(bases)))
            kind, data = mutate(bases[base], rng)
            path.write_bytes(data)
            outcome, detail = run_child(path, timeout_s)
            counts["mutants"] += 1
            counts[outcome] += 1
            by_kind.setdefault(kind, dict.fromkeys(OUTCOMES, 0))[outcome] += 1
            if outcome in ("crashes", "hangs"):
                if len(first_bad) < show:
                    first_bad.append(f"seed {s} ({kind}, base {base}): {outcome}: {detail}")
                if keep is not None:
                    keep.mkdir(parents=True, exist_ok=True)
                    (keep / f"seed-{s}.mcap").write_bytes(data)
    for kind in sorted(by_kind):
        say(f"{kind:>11}: " + ", ".join(f"{k} {v}" for k, v in by_kind[kind].items()))
    for line in first_bad:
        say(line)
    return counts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mutants", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timeout-s", type=float, default=10.0, help="per mutant; past it is a hang")
    ap.add_argument("--keep", type=Path, default=None, help="write crashing / hanging mutants here")
    args = ap.parse_args()
    t0 = time.perf_counter()
    counts = fuzz(args.mutants, args.seed, args.timeout_s, args.keep)
    print(f"{counts['mutants']} mutants in {time.perf_counter() - t0:.1f} s")
    print(json.dumps(counts))


if __name__ == "__main__":
    main()
