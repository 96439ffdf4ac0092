"""Γ (Eqn 2.12): the point cloud generator, a simulated structured-light measurement.

One call to :func:`measure` does what the instrument does at one viewpoint. The camera's rays
meet the as-built part (Open3D ray casting). A second cast toward the projector finds the
shadows. Phong shading with the true material and 1/d² fall-off gives each pixel's fringe
offset and amplitude, and defocus blur and the pixel aperture lower the amplitude. The
phase-shifted images of every fringe level get read and shot noise and are clipped and
quantised. The image processor then decodes and unwraps the phase, names a cause for every
pixel it rejects, and triangulates the rest with the *nominal* sensor pose. The world's truth
(true pose, true materials, deviation) is used only to make the images; the simulator's own
cause map is kept beside the sensor's so tests can measure how often the sensor is right.

The package follows the instrument's seams:

- :mod:`~core.scanner.world_scene`: the world's scene, built once per world;
- :mod:`~core.scanner.scene`: :class:`Scan` and :func:`measure`;
- :mod:`~core.scanner.illumination`: camera rays, the surface they hit, shading;
- :mod:`~core.scanner.exposure`: frames, their sums, noise;
- :mod:`~core.scanner.processing`: decoding, triangulation, verdicts, depth normals.
"""

from core.scanner.exposure import PIECES, frame_sums, gaussian_sums
from core.scanner.illumination import NO_HIT
from core.scanner.processing import (BACKGROUND, CAUSE_NAMES, GLARE, GRAZING, LOW_CONTRAST,
                                     OUT_OF_FOCUS, SHADOW, VALID, pixel_verdicts)
from core.scanner.scene import Scan, measure, white_frame
from core.scanner.world_scene import WorldScene, build_world_scene

__all__ = ["BACKGROUND", "CAUSE_NAMES", "GLARE", "GRAZING", "LOW_CONTRAST", "NO_HIT",
           "OUT_OF_FOCUS", "PIECES", "SHADOW", "VALID", "Scan", "WorldScene",
           "build_world_scene", "frame_sums", "gaussian_sums", "measure", "pixel_verdicts",
           "white_frame"]
