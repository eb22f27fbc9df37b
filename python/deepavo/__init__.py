"""deepavo from Python: the streaming odometer, the weight-free flow and the KITTI evaluation
of the deepavo engine, in-process.

This module checks and converts arrays; the work is done by the Rust engine (``_native``,
a thin layer over ``pipeline::Tracker``, ``flow`` and ``eval``), which releases
the GIL while it runs.
"""

from __future__ import annotations

import json
import os
from typing import Optional, Tuple

import numpy as np

from . import _native

__all__ = ["Odometer", "frames", "trajectory", "flow", "evaluate", "__version__"]

#: The package's version, the engine's (one workspace version, also `deepavo_version()` in C).
__version__: str = _native.__version__


def _frame(name: str, frame) -> Tuple[bytes, int, int, int]:
    """A uint8 (H, W, 3) RGB or (H, W) grey C-contiguous array as (bytes, w, h, channels)."""
    if not isinstance(frame, np.ndarray):
        raise ValueError(f"{name}: expected a numpy array of shape (H, W, 3) and dtype uint8, got {type(frame).__name__}")
    if frame.dtype != np.uint8:
        raise ValueError(f"{name}: dtype is {frame.dtype}, expected uint8 (8-bit RGB or grey)")
    if frame.ndim == 3 and frame.shape[2] == 3:
        channels = 3
    elif frame.ndim == 2:
        channels = 1
    else:
        raise ValueError(f"{name}: shape is {frame.shape}, expected (H, W, 3) RGB or (H, W) grey")
    if not frame.flags["C_CONTIGUOUS"]:
        raise ValueError(f"{name}: the array is not C-contiguous; pass np.ascontiguousarray({name})")
    height, width = frame.shape[:2]
    if height == 0 or width == 0:
        raise ValueError(f"{name}: shape is {frame.shape}, expected at least one pixel")
    # The engine's frame bounds, checked before the one copy below (tobytes): a huge array
    # costs nothing to refuse.
    side, pixels = _native.MAX_FRAME_SIDE, _native.MAX_FRAME_PIXELS
    if height > side or width > side or height * width > pixels:
        raise ValueError(
            f"{name}: shape is {frame.shape}, expected at most {side} pixels per side and {pixels} pixels in all"
        )
    return frame.tobytes(), width, height, channels


class Odometer:
    """Monocular visual odometry, one frame at a time.

    ``weights``: a pose model (safetensors); None uses the shipped model built into the
    library. ``backend``: "auto" (a hardware GPU if there is one, else the CPU backend),
    "gpu" or "cpu". ``flow``: "model" (the flow setting the model was trained with), "dis"
    (dense inverse search, the default flow), or the TV-L1 presets "odometry" and "accurate".
    ``camera``: the frames' calibration, "fx,fy,cx,cy" or "fx,fy,cx,cy,k1,k2,p1,p2[,k3]" in
    pixels of the frames (``deepavo run --camera``): each frame is resampled into the
    model's camera; None takes the frames as the model's camera.
    """

    def __init__(self, weights: Optional[str | os.PathLike] = None, backend: str = "auto", flow: str = "model",
                 camera: Optional[str] = None):
        path = None if weights is None else os.fspath(weights)
        self._native = _native.NativeOdometer(path, backend, flow, camera)

    def push(self, frame: np.ndarray, time: Optional[float] = None) -> Optional[Tuple[float, float]]:
        """Pushes the next frame, (H, W, 3) RGB or (H, W) grey uint8, every frame of a
        sequence the first one's size, optionally with the time it was taken (seconds,
        increasing within a sequence; what ``tum_line`` writes). Returns (dp, dphi): the
        distance (m) and yaw change (rad) from the previous frame, or None for the first
        frame of a sequence."""
        data, width, height, channels = _frame("frame", frame)
        return self._native.push(data, width, height, channels, None if time is None else float(time))

    def tum_line(self) -> str:
        """The last frame's pose as a TUM line, ``timestamp tx ty tz qx qy qz qw`` (what evo
        reads); the frames must have been pushed with their times."""
        return self._native.tum_line()

    @property
    def pose(self) -> np.ndarray:
        """The pose of the last frame relative to the first, (3, 4) float64 [R | t] in KITTI
        camera axes (x right, y down, z forward)."""
        return np.asarray(self._native.pose(), dtype=np.float64).reshape(3, 4)

    @property
    def frames(self) -> int:
        """Frames pushed since the start of the sequence."""
        return self._native.frames()

    def reset(self) -> None:
        """Starts a new sequence: the next frame is frame 0 at the identity."""
        self._native.reset()

    def describe(self) -> str:
        """Which backend and adapter run the odometer."""
        return self._native.describe()

    def __repr__(self) -> str:
        return f"deepavo.Odometer({self.describe()}, {self.frames} frames)"

    def __copy__(self):
        raise TypeError("a deepavo.Odometer holds one streaming tracker and cannot be copied; create another Odometer")

    def __deepcopy__(self, memo):
        self.__copy__()

    def __reduce_ex__(self, protocol):
        raise TypeError("a deepavo.Odometer holds one streaming tracker and cannot be pickled; create another Odometer")


def frames(path: str | os.PathLike, topic: Optional[str] = None):
    """The frames of a recording with their times, as ``deepavo run`` reads them: a ROS 2 bag
    in MCAP (the ``.mcap`` file or the rosbag2 folder; ``topic`` picks the image topic, the
    header stamps are the times) or a video (through the system ``ffmpeg``; the stream's
    times). Yields ``(time, frame)``, ``frame`` a uint8 (H, W, 3) RGB array. A bag is checked
    whole when the iterator is made, so a bad bag raises before the first frame."""
    return _frames(_native.NativeFrames(os.fspath(path), topic))


def _frames(native):
    while True:
        item = native.next()
        if item is None:
            return
        time, pixels, width, height = item
        yield time, np.frombuffer(pixels, dtype=np.uint8).reshape(height, width, 3)


def trajectory(path: str | os.PathLike, topic: Optional[str] = None, weights: Optional[str | os.PathLike] = None,
               backend: str = "auto", flow: str = "model", camera: Optional[str] = None):
    """``deepavo run`` on a recording, in-process: yields ``(time, pose)`` per frame, ``pose``
    the (3, 4) pose of that frame relative to the first, as `Odometer.pose` gives it
    (`frames` says what is read). The frames' camera is ``camera`` (as `Odometer` takes it;
    "none": the model's camera), else a bag's CameraInfo, as ``deepavo run`` does."""
    native = _native.NativeFrames(os.fspath(path), topic)
    odometer = Odometer(weights, backend=backend, flow=flow, camera=camera)
    if camera is None:
        native.calibrate(odometer._native)
    for time, frame in _frames(native):
        odometer.push(frame, time=time)
        yield time, odometer.pose


def flow(img1: np.ndarray, img2: np.ndarray, backend: str = "auto", preset: str = "dis",
         settings: dict | None = None) -> np.ndarray:
    """Dense optical flow from img1 to img2 (same shape, (H, W, 3) RGB or (H, W) grey uint8)
    with a weight-free flow: ``preset`` "dis" (dense inverse search, the default, as
    ``deepavo flow``) or the TV-L1 presets "odometry" and "accurate" (``deepavo flow
    --method tvl1 --preset``), with ``settings`` changing its parameters as ``deepavo flow
    --set KEY=VALUE`` does (e.g. ``{"full_refine_iterations": 1}``: a refinement at full
    resolution, for more of Middlebury's sub-pixel accuracy). Returns (H, W, 2)
    float32: [..., 0] = u (pixels, +x right), [..., 1] = v (+y down)."""
    a, width, height, channels = _frame("img1", img1)
    b, *other = _frame("img2", img2)
    if tuple(other) != (width, height, channels):
        raise ValueError(f"img2: shape is {img2.shape}, img1's is {img1.shape}; expected the same")
    pairs = [f"{key}={value}" for key, value in (settings or {}).items()]
    planar = np.frombuffer(_native.flow(a, b, (width, height, channels), backend, preset, pairs), dtype=np.float32)
    return np.ascontiguousarray(planar.reshape(2, height, width).transpose(1, 2, 0))


def _poses(name: str, poses) -> list:
    array = np.asarray(poses, dtype=np.float64)
    if array.ndim == 3 and array.shape[1:] == (3, 4):
        array = array.reshape(-1, 12)
    if array.ndim != 2 or array.shape[1] != 12:
        raise ValueError(f"{name}: shape is {array.shape}, expected (N, 3, 4) or (N, 12) poses")
    if not np.isfinite(array).all():
        raise ValueError(f"{name}: contains NaN or infinite values")
    return array.tolist()


def evaluate(gt_poses, est_poses, align: str = "none", name: str = "sequence") -> dict:
    """The KITTI metric (t_rel %, r_rel deg/100 m over 100-800 m segments), ATE and RPE of
    ``est_poses`` against ``gt_poses`` ((N, 3, 4) or (N, 12) KITTI poses, one per frame),
    as the dict ``deepavo eval --json`` prints (same keys). ``align``: "none", "se3" or
    "sim3" (for the ATE)."""
    return json.loads(_native.evaluate_json(_poses("gt_poses", gt_poses), _poses("est_poses", est_poses), align, name))
