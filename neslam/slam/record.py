"""What a run hands to its outputs: :class:`RunRecord`.

:meth:`neslam.slam.system.NeSLAM.run` returns one. The finish (:func:`neslam.slam.outputs.
finish_run`) and the metrics of a stopped run read only the record, never the system: the
trajectory and keyframes, the map, each component's own summary, the timings and the depth
priors the run already computed for its keyframes.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch


@dataclass
class RunRecord(Mapping):
    """One run's results.

    Attributes:
        cfg: the run's ``SLAMConfig`` (with ``dataset`` resolved from ``auto``).
        state: the run state (``RunState``): stamps, poses, frame indices, keyframes,
            tracking failures, skipped and handed-over mapping turns.
        field: the map (``NeuralField``), None when no frame was mapped.
        tracking: the tracking front end's summary (odometry failures, keypoint figures).
        mapping: the mapper's summary (rolled-back calls, bundle adjustment, final pass).
        timing: :meth:`NeSLAM.timings` of the frame loop.
        keypoint_net: the detector as online refinement left it, None when it never ran.
        keypoint_refinements: how many refinements it had.
        resumed_at: the frame a resumed run continued from (None: it ran from the start).
        started: ``time.perf_counter()`` when ``run`` began (None where unknown).
        metrics: what metrics.json holds, once written (indexing the record reads it).
    """

    cfg: object
    state: object
    field: object | None = None
    tracking: dict = dataclasses.field(default_factory=dict)
    mapping: dict = dataclasses.field(default_factory=dict)
    timing: dict = dataclasses.field(default_factory=dict)
    keypoint_net: object | None = None
    keypoint_refinements: int = 0
    resumed_at: int | None = None
    started: float | None = None
    metrics: dict = dataclasses.field(default_factory=dict)

    # -- the trajectory ------------------------------------------------------------------------
    @property
    def stamps(self) -> np.ndarray:
        """``(N,)`` float64 timestamps of the tracked frames."""
        return np.asarray(self.state.stamps, dtype=np.float64)

    @property
    def poses(self) -> np.ndarray:
        """``(N, 4, 4)`` float64 camera-to-world poses of the tracked frames."""
        return self.state.pose_array()

    @property
    def keyframes(self) -> list:
        return self.state.keyframes

    def pose_of(self, index: int) -> np.ndarray | None:
        """The ``(4, 4)`` pose of frame ``index``, None where it was not tracked."""
        T = self.state.pose_of(index)
        return None if T is None else T.numpy()

    def priors(self) -> dict[int, tuple[torch.Tensor, torch.Tensor]]:
        """``{frame index: (D, S)}`` ``(H, W)``: the depth prior the run computed for each
        keyframe, as mapping used it."""
        return {kf.index: (kf.depth, kf.std) for kf in self.state.keyframes}

    # -- the metrics, read as the record's items (what ``run`` returned before) ----------------
    def __getitem__(self, key):
        return self.metrics[key]

    def __iter__(self):
        return iter(self.metrics)

    def __len__(self) -> int:
        return len(self.metrics)

