"""Lane detection from the camera image and the compass, with OpenCV (the perception module of S).

A detector receives the rendered RGB image and the compass heading, nothing else (no simulator state):

1. marking pixels: grey level above a threshold (white paint on dark asphalt), opened to remove speckle;
2. inverse perspective mapping onto the ground plane with the camera's known pose and intrinsics
   (``cv2.remap`` onto a bird's-eye grid 3.5-16 m ahead, +-8 m to the side, 10 x 5 cm cells);
3. each marking cell's lateral offset across the road, de-rotated by the compass heading, accumulated into
   a histogram (5 cm bins); its peaks are the markings' offsets from the car.

The detectors differ only in which markings they take as the ego lane's bounds:

- ``BaselineDetector`` is the simple pipeline the paper describes: the two markings nearest the car (the image
  centre), whichever side they are on, no lane-width prior, no memory. Lane detected iff two markings are
  found.
- ``FixedDetector`` removes the cause the study finds (the two nearest markings on one side taken as the
  ego lane when a heading or the environment car hides the other side): the nearest marking on each side,
  a pair accepted only if it is one lane width apart, a single marking turned into an estimate by the lane
  width, and an estimate that jumps from the last one rejected.

Each returns ``Detection(offset, detected, markings)``: the car's estimated deviation from the lane centre
(positive to the right), the flag, and the marking offsets it used.
"""

import dataclasses
import math

import numpy as np

from .model import LANE_WIDTH
from .world import Camera

THRESHOLD = 170
"""Grey level (0-255) above which a pixel is paint (markings ~242, asphalt ~78, the other car below 120)."""
MIN_SUPPORT = 12
"""Bird's-eye cells (10 x 5 cm) a peak needs: 0.06 m^2, 40 cm of marking."""
BIN = 0.05
PEAK_SEPARATION = 1.0


@dataclasses.dataclass(frozen=True)
class Detection:
    offset: float
    detected: bool
    markings: tuple
    """Offsets (m, positive to the right) of the markings taken as the ego lane's bounds."""
    candidates: tuple = ()
    """Every marking found."""


class GroundProjection:
    """Inverse perspective mapping for one camera: the image pixel each bird's-eye cell sees."""

    def __init__(self, camera: Camera, ahead=(3.5, 16.0), side: float = 8.0, cell=(0.1, 0.05)):
        self.camera = camera
        self.forward = np.arange(ahead[0], ahead[1], cell[0])
        self.lateral = np.arange(-side, side + 1e-9, cell[1])
        ff, qq = np.meshgrid(self.forward, self.lateral, indexing="ij")
        points = np.stack([ff, -qq, np.zeros_like(ff)], -1)  # car frame: y is left, q is right
        u, v = camera.project(points)
        self.map_u, self.map_v = u.astype(np.float32), v.astype(np.float32)
        self.ff, self.qq = ff, qq

    def birdseye(self, mask: np.ndarray) -> np.ndarray:
        import cv2
        out = cv2.remap(mask.astype(np.float32), self.map_u, self.map_v, cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        return out > 0.5


def paint_mask(image: np.ndarray) -> np.ndarray:
    """Marking pixels of an RGB image."""
    import cv2
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    _, mask = cv2.threshold(gray, THRESHOLD, 1, cv2.THRESH_BINARY)
    return mask


def marking_offsets(image: np.ndarray, heading: float, projection: GroundProjection) -> np.ndarray:
    """Lateral offsets (m, positive to the right, sorted) of the markings visible in ``image``, measured across
    the road from the car's rear axle with the compass ``heading``."""
    cells = projection.birdseye(paint_mask(image))
    f, q = projection.ff[cells], projection.qq[cells]
    across = f * math.sin(heading) + q * math.cos(heading)
    edges = np.arange(-12.0, 12.0 + BIN, BIN)
    counts, _ = np.histogram(across, bins=edges)
    smooth = np.convolve(counts, np.ones(5), mode="same")
    centres = 0.5 * (edges[1:] + edges[:-1])
    peaks = []
    for i in np.argsort(-smooth, kind="stable"):
        if smooth[i] < MIN_SUPPORT:
            break
        if all(abs(centres[i] - c) >= PEAK_SEPARATION for c in peaks):
            peaks.append(centres[i])
    refined = []
    for c in peaks:  # centroid of the cells within 20 cm of the peak
        near = np.abs(across - c) <= 0.2
        refined.append(float(np.mean(across[near])))
    return np.sort(np.array(refined))


class BaselineDetector:
    """The paper's simple pipeline: the two markings nearest the car bound the ego lane."""

    name = "baseline"

    def __init__(self, camera: Camera):
        self.projection = GroundProjection(camera)
        self.reset()

    def reset(self) -> None:
        pass

    def __call__(self, image, heading) -> Detection:
        found = marking_offsets(image, heading, self.projection)
        if found.size < 2:
            return Detection(0.0, False, (), tuple(found))
        pair = tuple(sorted(found[np.argsort(np.abs(found), kind="stable")[:2]]))
        return Detection(-0.5 * (pair[0] + pair[1]), True, pair, tuple(found))


class FixedDetector(BaselineDetector):
    """Side-aware bounds with a lane-width prior and temporal consistency (see the module's docstring)."""

    name = "fixed"
    WIDTH_TOLERANCE = 0.5
    MAX_JUMP = 0.6

    def reset(self) -> None:
        self.last = None

    def __call__(self, image, heading) -> Detection:
        found = marking_offsets(image, heading, self.projection)
        left = [m for m in found if -LANE_WIDTH <= m < 0]
        right = [m for m in found if 0 < m <= LANE_WIDTH]
        options = []  # (offset, markings) candidates, best first
        if left and right and abs(right[0] - left[-1] - LANE_WIDTH) <= self.WIDTH_TOLERANCE:
            options.append((-0.5 * (left[-1] + right[0]), (left[-1], right[0])))
        singles = [(-m - LANE_WIDTH / 2, (m,)) for m in left[-1:]] + [(-m + LANE_WIDTH / 2, (m,)) for m in right[:1]]
        reference = 0.0 if self.last is None else self.last
        options += sorted(singles, key=lambda option: abs(option[0] - reference))
        for offset, markings in options:
            if self.last is None or abs(offset - self.last) <= self.MAX_JUMP:
                self.last = offset
                return Detection(float(offset), True, tuple(markings), tuple(found))
        return Detection(0.0, False, (), tuple(found))


DETECTORS = {"baseline": BaselineDetector, "fixed": FixedDetector}
