"""The ``detect`` stage (:mod:`.stage`) and its kernel (:mod:`.sampling`: holes told from sampling gaps by the
local sampling's own statistics)."""

from .sampling import SamplingHoles, detect_sampling_holes
from .stage import Detect, find_holes, sampling_labels

__all__ = ["Detect", "find_holes", "sampling_labels", "detect_sampling_holes", "SamplingHoles"]
