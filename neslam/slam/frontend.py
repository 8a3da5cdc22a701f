"""The tracking front end: everything tracking needs of a frame besides the map.

One :class:`TrackingFrontEnd` per run owns

* the motion guess: constant velocity over the frame interval, checked against (or replaced
  by) frame-to-frame RGB-D odometry with ``tracking.motion_prior: odometry``;
* what the tracker reads of the frame (:class:`~neslam.slam.tracker.TrackTarget`): random
  pixels from the pixel-selector hook, or with ``tracking.selector: keypoints`` the keypoint
  front end's detections, their ICP pairs and the keyframes' reference terms;
* what it remembers of tracked frames and keyframes for the next ones, and moving that
  memory when bundle adjustment refines a keyframe.

The system's frame loop then reads load -> prior -> track -> record -> map
(:meth:`neslam.slam.system.NeSLAM._frame`).
"""

from __future__ import annotations

import contextlib
import dataclasses
from typing import Callable

import torch

from neslam.geometry import orthonormalize
from neslam.slam.motion import GAP_RATIO, constant_velocity, interval_ratio
from neslam.slam.tracker import Tracker, TrackResult, TrackTarget


def _no_stage(name: str):
    return contextlib.nullcontext()


def _no_note(line: str) -> None:
    pass


class TrackingFrontEnd:
    """Motion guess, tracking target and tracking memory of one run (see the module).

    Args:
        tracking: the run's ``TrackingConfig`` (``cfg.tracking``), the only config it reads.
        tracker: the pose optimiser (:class:`~neslam.slam.tracker.Tracker`).
        pixel_selector: hook ``(frame, n) -> uv (n, 2)`` of the random-pixel tracker.
        keypoints: the keypoint front end (``KeypointFrontend``), or None for random pixels.
        odometry: the RGB-D odometry guess (``OdometryPrior``), or None for constant velocity.
        note: ``note(line)`` records a line in the run's log (default: nothing).
        stage: ``stage(name)`` context manager timing a part (default: nothing).
    """

    def __init__(self, tracking, tracker: Tracker, pixel_selector, keypoints=None,
                 odometry=None, note: Callable[[str], None] | None = None, stage=None):
        self.cfg = tracking
        self.tracker = tracker
        self.pixel_selector = pixel_selector
        self.keypoints = keypoints
        self.odometry = odometry
        self.bind(note, stage)

    def bind(self, note: Callable[[str], None] | None = None, stage=None) -> None:
        """Where notes and stage timings go: a run's log and timers, which a checkpoint does
        not keep (bind them again after a restore)."""
        self.note = note or _no_note
        self.stage = stage or _no_stage

    def __getstate__(self) -> dict:
        return {**self.__dict__, "note": None, "stage": None}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.bind()

    @classmethod
    def from_config(cls, cfg, device, pixel_selector, note=None, stage=None) -> TrackingFrontEnd:
        """The front end a ``SLAMConfig`` asks for: its tracker, and the keypoint front end
        and odometry guess where ``tracking.selector`` / ``tracking.motion_prior`` name them
        (neither in mapping-only runs, which take their poses from the dataset)."""
        t = cfg.tracking
        keypoints = odometry = None
        if t.selector == "keypoints" and not cfg.mapping_only:
            from neslam.slam.keypoint_tracking import KeypointFrontend

            keypoints = KeypointFrontend.from_config(cfg, device)
        if t.motion_prior == "odometry" and not cfg.mapping_only:
            from neslam.slam.motion_prior import OdometryPrior

            odometry = OdometryPrior(t.max_translation, t.max_rotation_deg, t.odometry_points)
        return cls(t, Tracker(t, cfg.render, t.lr, cfg.seed, device), pixel_selector, keypoints,
                   odometry, note, stage)

    # --- per frame, in the order of the frame loop --------------------------------------------
    def detect(self, kf):
        """The frame's keypoints (``Detections``) on its prepared colour and prior depth, or
        None on random pixels."""
        if self.keypoints is None:
            return None
        with self.stage("detection"):
            return self.keypoints.detect(kf.color, kf.depth)

    def odometry_frame(self, frame, kf):
        """The frame the odometry prior reads: ``frame`` itself, or with
        ``tracking.odometry_depth: prior`` a copy holding the depth prior's D (``kf.depth``).
        Without an odometry prior nothing reads it: ``frame``."""
        if self.odometry is None or self.cfg.odometry_depth != "prior":
            return frame
        return dataclasses.replace(frame, depth=kf.depth.detach().float().cpu().numpy())

    def guess(self, frame, poses: list, stamps: list) -> tuple[torch.Tensor, bool]:
        """``(T_wc (4, 4) float64, odometry_ok)``: where tracking of ``frame`` starts, from the
        trajectory so far (``poses``, their ``stamps``; at least one). ``frame`` is what
        :meth:`odometry_frame` gives."""
        ratio = interval_ratio([*stamps[-2:], float(frame.timestamp)])
        guess = constant_velocity(poses[-1], poses[-2] if len(poses) > 1 else None, ratio)
        if self.odometry is None:
            return guess, False
        with self.stage("odometry"):
            # after dropped frames the motion is larger than OpenCV's odometry takes in one
            # step: it starts from the guess (per-step error 0.99 -> 0.57 cm on the gaps of
            # tum_fr1_rpy_200 with every 10th frame removed)
            guess, ok = self.odometry.guess(frame, guess, predict=ratio >= GAP_RATIO)
        if not ok:  # the previous frame is always remembered here
            self.note(f"frame {frame.index}: RGB-D odometry failed or jumped; "
                      f"constant-velocity guess used")
        return guess, ok

    def target(self, frame, kf, guess: torch.Tensor, det=None,
               odometry_ok: bool = False) -> tuple[TrackTarget, torch.Tensor]:
        """The tracker's target for ``frame`` (prepared as ``kf``) and the guess to start
        from: the keypoint fit's where it replaces the motion guess."""
        device = kf.depth.device
        K = frame.intrinsics.matrix_tensor(device)
        kps = icp = None
        refs: list = []
        if det is not None:
            # a dense-odometry guess beats the keypoint fit where it succeeded (per frame on
            # GT-pose maps of tum_fr1_rpy_200: 0.32 cm / 0.39 deg from GT against 0.48 / 0.45)
            if self.cfg.init_from_keypoints and not odometry_ok:
                init, n_inl = self.keypoints.initial_guess(det, guess, K)
                if init is not None:
                    guess = init
                else:
                    self.keypoints.init_failures.append(frame.index)
                    self.note(f"frame {frame.index}: keypoint initialisation failed ({n_inl} "
                              f"matches); motion-model guess used")
            kps, icp = self.keypoints.target_parts(det, frame.index)
            if kps is None:
                self.note(f"frame {frame.index}: {det.track_uv.shape[0]} keypoints with depth "
                          f"(< {self.cfg.min_keypoints}); random pixels used")
            refs = self.keypoints.reference_terms(det, guess, K, frame.width, frame.height)
        return TrackTarget(kf.color, kf.depth, kf.std, K, kps, icp, tuple(refs)), guess

    def track(self, field, frame, kf, guess: torch.Tensor, det=None,
              odometry_ok: bool = False) -> tuple[torch.Tensor, TrackResult]:
        """``(T_wc (4, 4) float64, result)`` of tracking ``frame`` against ``field`` from
        ``guess``; a failed frame keeps the guess (``result.ok`` False, noted in the log)."""
        with self.stage("tracking"):
            target, guess = self.target(frame, kf, guess.to(kf.depth.device), det, odometry_ok)
            res = self.tracker.track(field, target, guess.float(), self._select(frame))
        if not res.ok:
            self.note(f"frame {frame.index}: tracking failed ({res.reason}, loss "
                      f"{res.loss_init:.4g} -> {res.loss_final:.4g}); motion model used")
        return orthonormalize(res.pose.double()), res

    def _select(self, frame) -> Callable[[int], torch.Tensor]:
        """``select(n) -> uv (n, 2)`` of the random-pixel tracker for ``frame``: a selector
        with ``for_frame`` prepares the frame once, not on every iteration."""
        per_frame = getattr(self.pixel_selector, "for_frame", None)
        if per_frame is not None:
            return per_frame(frame)
        return lambda n: self.pixel_selector(frame, n)

    def remember(self, frame, det, kf_pose: torch.Tensor, pose: torch.Tensor) -> None:
        """After ``frame`` was tracked (``pose`` float64 on the CPU, ``kf_pose`` its float copy
        on the device): the next frame's ICP term and odometry start from it."""
        if det is not None:
            self.keypoints.remember(det, kf_pose, frame.index)
        if self.odometry is not None:
            self.odometry.remember(frame, pose)

    def keyframe(self, det, kf, field) -> None:
        """``kf`` became a keyframe: its keypoints join the ICP references, and every
        ``refine.every``-th keyframe refines the detector on views of ``field``."""
        if self.keypoints is None:
            return
        self.keypoints.remember_keyframe(det, kf.pose, kf.index)
        with self.stage("refinement"):
            self.keypoints.maybe_refine(kf, field)

    def move_frames(self, moved: dict) -> None:
        """Bundle adjustment moved frames ``{index: T_wc (4, 4)}``: so does the memory."""
        if self.keypoints is not None:
            self.keypoints.move_frames(moved)
        if self.odometry is not None:
            self.odometry.move_frames(moved)

    def summary(self) -> dict:
        """What metrics.json records of the front end (``tracking``)."""
        out: dict = {}
        if self.odometry is not None:
            out["odometry_failed_frames"] = list(self.odometry.failures)
            out["odometry_s"] = self.odometry.seconds
        if self.keypoints is not None:
            out["keypoints"] = self.keypoints.summary()
        return out
