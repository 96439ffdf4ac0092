"""Γ's exposure: the phase-shifted frames of every fringe level, with read and shot noise,
clipped at full scale and quantised (Eqn 2.5's noise model), and the per-pixel sums the image
processor reads (so no frame stack is kept); the black and white frames; the images the app
shows. Exposure runs in PIECES fixed pieces, so a seed gives one scan on any machine."""

from __future__ import annotations

import functools
import typing

import numpy as np

from core.model import fringe, sensor as instrument
from core.runtime.compiled import elementwise, in_ranges, jit, run_all
from core.scanner.illumination import Light
from core.model.sensor import Sensor, SensorConfig


PIECES = 4  # exposure runs in this many pieces (fixed, so a seed gives one scan everywhere)


class Pattern(typing.NamedTuple):
    """The clean fringe frames of each pixel: offset a (n,) DN, the projector's full white W
    (n,) DN (zero for a linear projector), amplitude b (L, n) DN and projected phase φ (L, n)
    rad per level, the projector's response ``gamma`` (:func:`core.model.sensor.fringe_level`)
    and the phase steps δ (N,) rad."""

    offset: np.ndarray
    white: np.ndarray
    amplitude: np.ndarray
    phases: np.ndarray
    gamma: float
    deltas: np.ndarray


class Reading(typing.NamedTuple):
    """The camera's reading of a frame: full scale (DN), read noise variance (DN²), gain
    (DN per electron) and rounding variance (DN²) (:func:`core.model.sensor.camera_noise`)."""

    full_dn: float
    read_variance: float
    gain: float
    rounding: float


class Sums(typing.NamedTuple):
    """The fringe sums the exposure kernels write per pixel (float32): the sum of every
    level's frames (n,), frames at full scale (n,), and per level Σ I·sin δ and Σ I·cos δ
    (L, n)."""

    level: np.ndarray
    saturated: np.ndarray
    sin: np.ndarray
    cos: np.ndarray


def _reading(sensor: SensorConfig) -> Reading:
    return Reading(float(sensor.full_scale_dn), *map(float, instrument.camera_noise(sensor)))


@jit
def _extreme_cosine(phase, steps):
    """max over the N steps of cos(φ + δ_k), the brightest step's share of b."""
    spacing = 2 * np.pi / steps
    r = phase - spacing * np.floor(phase / spacing)  # φ mod 2π/N
    return np.cos(min(r, spacing - r))


def take_shots(light: Light, device: Sensor, shots, rng, gamma: float = 1.0) -> dict:
    """Take M shots of the black, white and N-step fringe images of ``device``; sum what
    decoding needs.

    A camera frame is the clean level plus read and shot noise, clipped at 0 and full scale and
    quantised to whole DN. The black and white frames, and the fringe frames of every pixel
    that some fringe frame brings within 4σ of full scale or 2σ of zero, are exposed frame by
    frame exactly so (:func:`frame_sums`). Elsewhere no frame clips, so the fringe sums over N
    steps and M shots are Gaussian with the frames' summed variance (rounding counted as its
    1/12 DN² variance) and are drawn directly (:func:`gaussian_sums`): the same distribution, at a
    cost that does not grow with M.

    Returns
    -------
    dict of (n,) float
        ``black``, ``white`` and ``level`` (sums over frames), ``sin`` and ``cos`` ((L, n): per
        level Σ I·sin δ, Σ I·cos δ), ``saturated`` (frames at full scale) and ``peak`` (the
        brightest noiseless fringe frame).
    """
    sensor = device.config
    offset = light.ambient + light.full_white / 2
    n = len(offset)
    peak, near_limit = np.empty(n, np.float32), np.empty(n, np.bool_)
    in_ranges(_limits, n, offset, light.full_white, light.amplitude, light.phases,
              sensor.phase_steps, gamma, sensor.full_scale_dn, np.array(device.noise), peak,
              near_limit)
    out = {"peak": peak, "black": np.empty(n, np.float32), "white": np.empty(n, np.float32),
           **_new_sums(n, len(light.amplitude))}
    # each kind of exposure in pieces on the kernel threads, each piece with its own child
    # generator, each writing its own pixels of the sums
    fringes = (offset, light.amplitude, light.phases)
    response = {"white": light.full_white, "gamma": gamma}
    jobs = []
    for expose, pixels in (
            (functools.partial(_black_and_white, light.ambient, light.full_white), np.arange(n)),
            (functools.partial(frame_sums, *fringes, **response), np.flatnonzero(near_limit)),
            (functools.partial(gaussian_sums, *fringes, **response), np.flatnonzero(~near_limit))):
        jobs += [(index, expose) for index in np.array_split(pixels, PIECES // 2)]
    run_all([functools.partial(expose, sensor, shots, child, index, out)
             for (index, expose), child in zip(jobs, rng.spawn(len(jobs)))])
    return out


def _black_and_white(ambient, full_white, sensor: SensorConfig, shots, rng, index, out) -> None:
    """M shots of the black frame and the full-white frame at pixels ``index`` (m,), summed
    into ``out["black"]`` and ``out["white"]`` (n,) (DN)."""
    read_variance, gain, _ = instrument.camera_noise(sensor)
    _black_and_white_kernel(np.asarray(index, np.int64), ambient, full_white, shots, rng,
                            sensor.full_scale_dn, read_variance, gain, out["black"],
                            out["white"])


@jit
def _black_and_white_kernel(index, ambient, full_white, shots, rng, full_dn, read_variance,
                            gain, black, white):
    """:func:`_black_and_white`: frames read by :func:`_camera_dn`, noise drawn from ``rng``."""
    for j in range(len(index)):
        i = index[j]
        dark, lit = 0.0, 0.0
        for _ in range(shots):
            dark += _camera_dn(ambient[i], rng.standard_normal(), full_dn, read_variance, gain)
            lit += _camera_dn(ambient[i] + full_white[i], rng.standard_normal(), full_dn,
                              read_variance, gain)
        black[i], white[i] = dark, lit


@jit
def _limits(start, stop, offset, white, amplitude, phases, steps, gamma, full_dn, noise, peak,
            near_limit):
    """Per pixel: the brightest noiseless fringe frame (DN), and whether some frame comes
    within 4σ of full scale or 2σ of zero (where a frame can clip). The projector's response
    keeps the order of the steps, so the brightest and darkest are those of the cosine."""
    for i in range(start, stop):
        brightest, darkest = -np.inf, np.inf
        for level in range(len(amplitude)):
            b, p = amplitude[level, i], phases[level, i]
            bright = _extreme_cosine(p, steps)
            # with N even, φ + π is φ shifted by N/2 steps: the darkest step mirrors the brightest
            dark = bright if steps % 2 == 0 else _extreme_cosine(p + np.pi, steps)
            brightest = max(brightest,
                            instrument.fringe_level(offset[i], white[i], b, bright, gamma))
            darkest = min(darkest, instrument.fringe_level(offset[i], white[i], b, -dark, gamma))
        peak[i] = brightest
        # saturation must be seen where it can happen (4σ); clipping at 0 from 2σ away biases
        # a frame by under 0.01σ, far below its noise
        near_limit[i] = (
            brightest + 4 * instrument.noise_sigma_dn(brightest, noise[0], noise[1], noise[2])
            >= full_dn
            or darkest - 2 * instrument.noise_sigma_dn(darkest, noise[0], noise[1], noise[2])
            <= 0)


def _new_sums(n: int, levels: int) -> dict:
    """Room for the fringe sums of n pixels and ``levels`` fringe levels (float32), each pixel
    to be written by one exposure."""
    return {"level": np.empty(n, np.float32), "saturated": np.zeros(n, np.float32),
            "sin": np.empty((levels, n), np.float32), "cos": np.empty((levels, n), np.float32)}


@jit
def _camera_dn(clean, z, full_dn, read_variance, gain):
    """One camera reading (DN) of a ``clean`` level with standard normal noise ``z``: read
    and shot noise, clipped to [0, full scale], rounded (the rounding adds its own noise)."""
    noisy = clean + instrument.noise_sigma_dn(clean, read_variance, gain, 0.0) * z
    return np.rint(min(max(noisy, 0.0), full_dn))


@jit
def _camera_reading_each(out, c):
    """:func:`_camera_dn` at each element of the columns c."""
    for i in range(out.size):
        out[i] = _camera_dn(c[0][i], c[1][i], c[2][i], c[3][i], c[4][i])


_camera_reading = elementwise(_camera_reading_each)


def noisy_frame(clean, sensor: SensorConfig, rng) -> np.ndarray:
    """One camera frame: ``clean`` (n,) DN plus noise, clipped to [0, full scale], rounded."""
    read_variance, gain, _ = instrument.camera_noise(sensor)
    return _camera_reading(clean, rng.standard_normal(np.shape(clean), dtype=np.float32),
                           sensor.full_scale_dn, read_variance, gain)


def frame_sums(offset, amplitude, phases, sensor: SensorConfig, shots, rng, index=None,
            out=None, *, white=None, gamma: float = 1.0) -> dict:
    """The fringe sums of :func:`take_shots`, frame by frame (noise, clipping, quantisation).

    Parameters
    ----------
    offset : (n,) float32
        Fringe offset a (DN).
    amplitude, phases : (L, n) float32, or L arrays (n,)
        Fringe amplitude b (DN) and projected phase φ (rad) per level.
    index : (m,) int, optional
        The pixels to expose (default all); ``out`` (from :func:`_new_sums`) receives them.
    white : (n,) float32, optional
        The projector's full white W (DN), needed only for a ``gamma`` other than 1.
    gamma : float
        The projector's response (:func:`core.model.sensor.fringe_level`).
    """
    pattern, index, out, sums = _sums_args(offset, amplitude, phases, index, out, white, gamma,
                                           sensor)
    _frames_kernel(index, pattern, shots, rng, _reading(sensor), sums)
    return out


def _white(white, offset, gamma) -> np.ndarray:
    """Full white W (n,) float32 for the kernels (unused, and zero, for a linear projector)."""
    if gamma == 1.0 or white is None:
        if gamma != 1.0:
            raise ValueError("a projector gamma other than 1 needs the full white W")
        return np.zeros(len(offset), np.float32)
    return np.ascontiguousarray(white, np.float32)


def _sums_args(offset, amplitude, phases, index, out, white, gamma, sensor: SensorConfig):
    """The kernels' :class:`Pattern`, the pixels ``index`` (m,) int64 (default all), the
    sums ``out`` (from :func:`_new_sums` if None) and its arrays as :class:`Sums`."""
    offset = np.ascontiguousarray(offset, np.float32)
    amplitude = np.ascontiguousarray(amplitude, np.float32).reshape(-1, len(offset))
    phases = np.ascontiguousarray(phases, np.float32).reshape(-1, len(offset))
    index = np.arange(len(offset)) if index is None else np.asarray(index, np.int64)
    pattern = Pattern(offset, _white(white, offset, gamma), amplitude, phases, float(gamma),
                      fringe.shifts(sensor.phase_steps))
    out = out or _new_sums(len(offset), len(amplitude))
    return pattern, index, out, Sums(*(out[key] for key in Sums._fields))


@jit
def _frames_kernel(index, pattern, shots, rng, reading, out):
    """For pixels ``index``: I = a + b·cos(φ + δ) per shot, level and step of ``pattern``
    (through the projector's response, :func:`core.model.sensor.fringe_level`), read by
    :func:`_camera_dn` with noise drawn from ``rng``, summed into the :class:`Sums` ``out``:
    the level sum, frames at full scale, and per level Σ I·sin δ and Σ I·cos δ."""
    offset, white, amplitude, phases = pattern.offset, pattern.white, pattern.amplitude, \
        pattern.phases
    deltas, gamma, full_dn = pattern.deltas, pattern.gamma, reading.full_dn
    levels, steps = len(amplitude), len(deltas)
    for j in range(len(index)):
        i = index[j]
        total, full = 0.0, 0.0
        for level in range(levels):
            b, c, s = amplitude[level, i], np.cos(phases[level, i]), np.sin(phases[level, i])
            sin_sum, cos_sum = 0.0, 0.0
            for _ in range(shots):
                for k in range(steps):
                    clean = instrument.fringe_level(
                        offset[i], white[i], b, c * np.cos(deltas[k]) - s * np.sin(deltas[k]),
                        gamma)
                    image = _camera_dn(clean, rng.standard_normal(), full_dn,
                                       reading.read_variance, reading.gain)
                    full += image >= full_dn
                    total += image
                    sin_sum += image * np.sin(deltas[k])
                    cos_sum += image * np.cos(deltas[k])
            out.sin[level, i], out.cos[level, i] = sin_sum, cos_sum
        out.level[i], out.saturated[i] = total, full


def gaussian_sums(offset, amplitude, phases, sensor: SensorConfig, shots, rng, index=None,
          out=None, *, white=None, gamma: float = 1.0) -> dict:
    """The fringe sums of :func:`take_shots` drawn as Gaussians, for pixels no frame clips.

    Σ_k I_k·sin δ_k over N steps and M shots has mean −(N·M/2)·b·sin φ and variance
    M·Σ_k σ²(I_k)·sin² δ_k; likewise for cos, with covariance M·Σ_k σ²(I_k)·sin δ_k·cos δ_k
    (zero unless N = 3). The level sum's small correlation with them is left out. Arguments
    as :func:`frame_sums`. A projector whose ``gamma`` is not 1 makes frames that are not
    cosines: their means and variances are then summed frame by frame
    (:func:`_sums_gamma_kernel`).
    """
    pattern, index, out, sums = _sums_args(offset, amplitude, phases, index, out, white, gamma,
                                           sensor)
    deltas, reading = pattern.deltas, _reading(sensor)
    if gamma != 1.0:
        _sums_gamma_kernel(index, pattern, shots, rng, reading, sums)
        return out
    # σ²(I) is affine in I, so each variance is that at the offset plus g·b times a
    # trigonometric sum over the steps: Σ w(δ)·cos(φ + δ) = cos φ·Σ w cos δ − sin φ·Σ w sin δ
    weights = np.array([np.sin(deltas) ** 2, np.cos(deltas) ** 2, np.sin(deltas) * np.cos(deltas)])
    trig = np.column_stack([weights.sum(axis=1), weights @ np.cos(deltas),
                            weights @ np.sin(deltas)])  # rows ss, cc, sc
    _sums_kernel(index, pattern, trig, shots, rng, reading, sums)
    return out


@jit
def _sums_kernel(index, pattern, trig, shots, rng, reading, out):
    """For pixels ``index``: the level sum and, per level, the correlated Gaussian pair
    (Σ I·sin δ, Σ I·cos δ) of :func:`gaussian_sums` for a linear projector, from standard normals
    drawn from ``rng``, into the :class:`Sums` ``out``; ``trig`` (3, 3) holds the step
    weights' sums (rows ss, cc, sc)."""
    offset, amplitude, phases = pattern.offset, pattern.amplitude, pattern.phases
    level_sum, sin_sums, cos_sums = out.level, out.sin, out.cos
    levels, n, m = len(amplitude), len(pattern.deltas), shots
    gain = m * reading.gain  # M shots of σ²(I) = read² + g·I + 1/12
    for j in range(len(index)):
        i = index[j]
        base = m * instrument.noise_sigma_dn(offset[i], reading.read_variance, reading.gain,
                                             reading.rounding) ** 2
        level_sum[i] = (levels * n * m * offset[i]
                        + np.sqrt(levels * n * base) * rng.standard_normal())
        for level in range(levels):
            b, c, s = amplitude[level, i], np.cos(phases[level, i]), np.sin(phases[level, i])
            v_ss = base * trig[0, 0] + gain * b * (c * trig[0, 1] - s * trig[0, 2])
            v_cc = base * trig[1, 0] + gain * b * (c * trig[1, 1] - s * trig[1, 2])
            v_sc = base * trig[2, 0] + gain * b * (c * trig[2, 1] - s * trig[2, 2])
            z1, z2 = rng.standard_normal(), rng.standard_normal()
            a = np.sqrt(v_ss)
            sin_sums[level, i] = -n * m / 2 * b * s + a * z1
            cos_sums[level, i] = (n * m / 2 * b * c + v_sc / a * z1
                                  + np.sqrt(max(v_cc - v_sc ** 2 / v_ss, 0.0)) * z2)


@jit
def _sums_gamma_kernel(index, pattern, shots, rng, reading, out):
    """:func:`_sums_kernel` for frames through a non-linear projector: per pixel and level
    the means M·Σ I_k·sin δ_k, M·Σ I_k·cos δ_k of the clean frames I_k
    (:func:`core.model.sensor.fringe_level`), their variances M·Σ σ²(I_k)·sin² δ_k, ... and
    covariance, drawn as a correlated Gaussian pair (standard normals in the same order)."""
    offset, white, amplitude, phases = pattern.offset, pattern.white, pattern.amplitude, \
        pattern.phases
    deltas, gamma, level_sum, sin_sums, cos_sums = pattern.deltas, pattern.gamma, out.level, \
        out.sin, out.cos
    noise = (reading.read_variance, reading.gain, reading.rounding)
    levels, n, m = len(amplitude), len(deltas), shots
    clean = np.empty((levels, n))  # one pixel's clean frames
    for j in range(len(index)):
        i = index[j]
        total, variance = 0.0, 0.0
        for level in range(levels):
            for k in range(n):
                level_k = instrument.fringe_level(offset[i], white[i], amplitude[level, i],
                                                  np.cos(phases[level, i] + deltas[k]), gamma)
                clean[level, k] = level_k
                total += level_k
                variance += instrument.noise_sigma_dn(level_k, noise[0], noise[1], noise[2]) ** 2
        level_sum[i] = m * total + np.sqrt(m * variance) * rng.standard_normal()
        for level in range(levels):
            mean_s, mean_c, v_ss, v_cc, v_sc = 0.0, 0.0, 0.0, 0.0, 0.0
            for k in range(n):
                var = m * instrument.noise_sigma_dn(clean[level, k], noise[0], noise[1],
                                                    noise[2]) ** 2
                sd, cd = np.sin(deltas[k]), np.cos(deltas[k])
                mean_s += m * clean[level, k] * sd
                mean_c += m * clean[level, k] * cd
                v_ss += var * sd * sd
                v_cc += var * cd * cd
                v_sc += var * sd * cd
            z1, z2 = rng.standard_normal(), rng.standard_normal()
            a = np.sqrt(v_ss)
            sin_sums[level, i] = mean_s + a * z1
            cos_sums[level, i] = (mean_c + v_sc / a * z1
                                  + np.sqrt(max(v_cc - v_sc ** 2 / v_ss, 0.0)) * z2)


@jit
def _fringe_levels_each(out, c):
    """:func:`core.model.sensor.fringe_level` at each element of the columns c."""
    for i in range(out.size):
        out[i] = instrument.fringe_level(c[0][i], c[1][i], c[2][i], c[3][i], c[4][i])


_fringe_levels = elementwise(_fringe_levels_each)


def display_images(light: Light, sensor: SensorConfig, rng, shape, gamma: float = 1.0):
    """One fringe image (finest level, first step) and the white image, as a camera saw them."""
    offset = light.ambient + light.full_white / 2
    fine = noisy_frame(_fringe_levels(offset, light.full_white, light.amplitude[-1],
                                 np.cos(light.phases[-1]), gamma), sensor, rng)
    white = noisy_frame(light.ambient + light.full_white, sensor, rng)
    scale = 255.0 / sensor.full_scale_dn  # 8-bit pictures whatever the camera's depth
    return (to_image(fine * scale, light.pixels, shape),
            to_image(white * scale, light.pixels, shape))


def to_image(values, pixels, shape) -> np.ndarray:
    image = np.zeros(shape[0] * shape[1], np.uint8)
    image[pixels] = np.clip(values, 0, 255).astype(np.uint8)
    return image.reshape(shape)
