"""The pipeline room: a run from a recording to its outputs.

``run.py`` (``process``, resume, the chunk loop), ``session.py`` (what a process opens for a run),
``stages.py`` (the per-chunk stages), ``calibration.py`` (rig and landmark calibration, settled
before the stages are built), ``visuals.py`` (what run.rrd shows), ``outputs.py`` (the output
folder: lock, ``--overwrite``, run.log), ``optional.py`` (stages whose failure never ends a run).
"""

from mvhmr_logs.pipeline.calibration import LANDMARKS_FILE, RIG_FILE
from mvhmr_logs.pipeline.optional import optional_stage
from mvhmr_logs.pipeline.run import ProcessResult, Progress, SimulatedCrash, process, process_chunks
from mvhmr_logs.pipeline.session import resolve_device, resolve_mode
from mvhmr_logs.pipeline.stages import PEOPLE_KEY, Pipeline

__all__ = [
    "LANDMARKS_FILE",
    "PEOPLE_KEY",
    "RIG_FILE",
    "Pipeline",
    "ProcessResult",
    "Progress",
    "SimulatedCrash",
    "optional_stage",
    "process",
    "process_chunks",
    "resolve_device",
    "resolve_mode",
]
