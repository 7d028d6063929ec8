"""``project``: fit a frame and bin the scan into a height field; for object scans, a frame per hole.

* :mod:`.stage` -- the stage, the global frame (robust best plane turned to the footprint, an axis or a normal)
  and the binning;
* :mod:`.local_frames` -- the kernels of per-hole frames: welding, boundary loops and the border rule,
  neighbourhoods along the surface, and the height-field check of a frame.
"""

from .stage import (Project, aligned_to_footprint, axis_frame, bin_heights, face_coverage, fit_plane_frame,
                    folded_fraction, footprint_alignment, frame_from_normal, median_spacing, normal_frame)

__all__ = ["Project", "frame_from_normal", "fit_plane_frame", "axis_frame", "normal_frame", "median_spacing",
           "bin_heights", "folded_fraction", "face_coverage", "footprint_alignment", "aligned_to_footprint"]
