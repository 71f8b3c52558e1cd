"""The models a batch loads once: the body model and the detector, per setting, handed to each
recording's run as if freshly built (``pipeline.process(..., models=...)``).

A run may redefine its body model's keypoints (the landmark self-calibration replaces the
regressors of the instance it is given), so each run gets a shallow copy, whose new regressors
never reach the shared one (``BodyModel.replace_regressors``). The detector's tracking state
(BlazePose's tracked crops, its track ids) is put back to what it was when built. The ``log``
detector reads the recording it is made for, so it is never shared.
"""

from __future__ import annotations

import copy
from typing import Any

from mvhmr_logs.settings import ProcessOptions


class SharedModels:
    """Built models by the settings they were built for; ``for_options`` hands them out."""

    def __init__(self) -> None:
        self._bodies: dict[tuple, Any] = {}
        self._detectors: dict[tuple, tuple[Any, Any]] = {}  # key → (detector, its state when built)
        self.loads = 0  # models built so far (a test counts them)

    def for_options(self, options: ProcessOptions) -> dict[str, Any]:
        """``{"body": ..., "detector": ...}`` for a run with ``options`` (no detector for ``log``; nothing
        where its device is unavailable)."""
        import torch

        from mvhmr_logs.body import load_body_model

        device = options.device
        if device == "auto":  # as pipeline.resolve_device
            device = "cuda" if torch.cuda.is_available() else "cpu"
        if device.startswith("cuda") and not torch.cuda.is_available():
            return {}  # the run refuses it in one line (pipeline.resolve_device)
        key = (options.body_model, str(options.smpl_model), device)
        if key not in self._bodies:
            self._bodies[key] = load_body_model(
                options.body_model, smpl_model_path=options.smpl_model, device=device
            )
            self.loads += 1
        models: dict[str, Any] = {"body": copy.copy(self._bodies[key])}
        if options.detector != "log":
            models["detector"] = self._detector(options)
        return models

    def _detector(self, options: ProcessOptions) -> Any:
        from mvhmr_logs.detect import make_detector

        # what pipeline.stages.build_models builds it from, but the recording (only the log detector's)
        settings = {"models_dir": options.models_dir, "weights": options.detector_weights,
                    "max_people": options.people_per_view, "flip_test": options.uses_flip_test()}
        key = (options.detector, *(str(v) for v in settings.values()))
        if key not in self._detectors:
            detector = make_detector(options.detector, recording=options.input, **settings)
            self._detectors[key] = (detector, copy.deepcopy(detector.state()))
            self.loads += 1
        detector, fresh = self._detectors[key]
        detector.reset()
        detector.restore(copy.deepcopy(fresh))
        return detector
