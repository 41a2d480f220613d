"""Frame times, image errors against a ground truth, Cycles noise, memory.

Image errors go through OpenImageIO's ImageBufAlgo (compare, computePixelStats, and a covered
mask made with ImageBufAlgo), on premultiplied linear RGBA (H, W, 4) float32 arrays.
"""

import math
import resource

import numpy as np

from .cycles_reference import bundled_modules

COVERED_ALPHA = 0.01     # a pixel is covered where the reference alpha exceeds this

ERROR_FIELDS = ("rmse", "rel_rmse_covered", "psnr_db", "max_abs", "alpha_rmse", "covered_pixels")


def _oiio():
    bundled_modules()
    import OpenImageIO
    return OpenImageIO


def image_buf(image):
    """An OpenImageIO ImageBuf holding ``image`` (H, W, C) float32."""
    oiio = _oiio()
    image = np.ascontiguousarray(image, dtype=np.float32)
    height, width, channels = image.shape
    buf = oiio.ImageBuf(oiio.ImageSpec(width, height, channels, oiio.FLOAT))
    buf.set_pixels(oiio.ROI(), image)
    return buf


def _channels(buf, first, last):
    oiio = _oiio()
    return oiio.ROI(0, buf.spec().width, 0, buf.spec().height, 0, 1, first, last)


def image_errors(image, reference):
    """Errors of ``image`` against ``reference`` (same shape (H, W, 4)).

    ``rmse`` over every pixel and RGB channel; ``rel_rmse_covered`` the RGB RMSE over covered
    pixels (reference alpha > 0.01) divided by the mean reference RGB there; ``psnr_db`` with the
    reference's brightest RGB value as the peak; ``max_abs`` the largest RGB difference;
    ``alpha_rmse`` over every pixel; ``covered_pixels``.
    """
    oiio = _oiio()
    alg = oiio.ImageBufAlgo
    if np.shape(image) != np.shape(reference):
        raise ValueError(f"image {np.shape(image)} and reference {np.shape(reference)} differ in size")
    a, b = image_buf(image), image_buf(reference)
    rgb, alpha = _channels(a, 0, 3), _channels(a, 3, 4)
    whole = alg.compare(a, b, 1e30, 1e30, roi=rgb)
    alpha_cmp = alg.compare(a, b, 1e30, 1e30, roi=alpha)
    # Covered mask: reference alpha above the threshold, as 0/1 by a steep clamped ramp.
    ref_alpha = alg.channels(b, (3,))
    mask = alg.clamp(alg.mul(alg.sub(ref_alpha, COVERED_ALPHA), 1e30), 0.0, 1.0)
    mask_rgb = alg.channels(mask, (0, 0, 0))
    diff = alg.mul(alg.sub(alg.channels(a, (0, 1, 2)), alg.channels(b, (0, 1, 2))), mask_rgb)
    diff_stats = alg.computePixelStats(diff)
    ref_stats = alg.computePixelStats(alg.mul(alg.channels(b, (0, 1, 2)), mask_rgb))
    covered = alg.computePixelStats(mask).avg[0] * a.spec().width * a.spec().height
    peak = max(alg.computePixelStats(alg.channels(b, (0, 1, 2))).max)
    if covered > 0.5:
        covered_rmse = math.sqrt(sum(diff_stats.sum2) / (3.0 * covered))
        covered_mean = sum(ref_stats.sum) / (3.0 * covered)
        relative = covered_rmse / covered_mean if covered_mean > 0 else math.inf
    else:
        relative = 0.0
    rmse = float(whole.rms_error)
    return {
        "rmse": rmse,
        "rel_rmse_covered": float(relative),
        "psnr_db": float(20.0 * math.log10(peak / rmse)) if rmse > 0 and peak > 0 else math.inf,
        "max_abs": float(whole.maxerror),
        "alpha_rmse": float(alpha_cmp.rms_error),
        "covered_pixels": int(round(covered)),
    }


def seed_noise(first, second):
    """Per-image noise of a Monte Carlo render from two seeds: ``(rmse, relative)``, where
    relative is over the covered pixels of their mean, divided by the mean radiance there.

    ``first - mean = (first - second) / 2``, so the per-image noise is sqrt 2 times the error of
    ``first`` against the mean; the mean of the two has 1/sqrt 2 of the per-image noise.
    """
    mean = 0.5 * (np.asarray(first, dtype=np.float32) + np.asarray(second, dtype=np.float32))
    against_mean = image_errors(first, mean)
    return (math.sqrt(2.0) * against_mean["rmse"], math.sqrt(2.0) * against_mean["rel_rmse_covered"])


def timing_summary(frame_ms, pass_ms, python_ms):
    """Median, min, max of the warm frame times, the median of each pass, the median Python time.

    ``frame_ms`` list of wall ms per frame; ``pass_ms`` list of dicts (FrameResult.timings);
    ``python_ms`` list of wall ms minus the passes' ms (time spent outside the passes).
    """
    frame = np.asarray(frame_ms, dtype=float)
    summary = {"frame_ms_median": float(np.median(frame)), "frame_ms_min": float(frame.min()),
               "frame_ms_max": float(frame.max()), "frames": int(len(frame)),
               "python_ms_median": float(np.median(python_ms))}
    for name in sorted({key for timings in pass_ms for key in timings}):
        values = [timings.get(name, 0.0) for timings in pass_ms]
        summary[f"pass_{name}_ms"] = float(np.median(values))
    return summary


def peak_memory_mb():
    """Peak resident memory of this process so far (Linux reports ru_maxrss in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _blackman_harris(offset, width):
    """Cycles' Blackman-Harris (film.cpp ``filter_func_blackman_harris`` at its doubled width):
    1 at the pixel centre, 0 at ``width`` pixels from it."""
    v = 2.0 * np.pi * (offset / (2.0 * width) + 0.5)
    return 0.35875 - 0.48829 * np.cos(v) + 0.14128 * np.cos(2.0 * v) - 0.01168 * np.cos(3.0 * v)


def pixel_filter_weights(pixels, subpixels, pixel_filter):
    """(pixels, pixels * subpixels) weights, each row summing to 1, that filter one axis of an
    image supersampled ``subpixels`` times into ``pixels`` pixels with Cycles' pixel filter
    ``(type, width)`` (bench/cycles_reference.PIXEL_FILTER): BOX over [-w/2, w/2] pixels,
    BLACKMAN_HARRIS over [-w, w]. Cycles draws x and y apart, so the filter is separable.
    Outside the image the supersampled image counts as empty (the clouds' background)."""
    kind, width = pixel_filter
    centres = np.arange(pixels) + 0.5
    samples = (np.arange(pixels * subpixels) + 0.5) / subpixels
    offset = samples[None, :] - centres[:, None]
    if kind == "BOX":
        weights = (np.abs(offset) < 0.5 * width).astype(float)
    elif kind == "BLACKMAN_HARRIS":
        weights = np.where(np.abs(offset) < width, _blackman_harris(offset, width), 0.0)
    else:
        raise ValueError(f"pixel filter {kind!r}: use BOX or BLACKMAN_HARRIS")
    if not np.all(weights.sum(axis=1) > 0):
        raise ValueError(f"a {kind} filter {width} px wide holds no sub-pixel of {subpixels} per pixel: "
                         f"widen it or render more sub-pixels")
    # Normalised over the whole filter (as Cycles' importance sampling is), not the image's part.
    return weights / _filter_sum(kind, width, subpixels)


def _filter_sum(kind, width, subpixels):
    """The sum of the filter's weights over its whole support on the sub-pixel grid (the row sum
    of a pixel far from the image's edges)."""
    reach = int(np.ceil(width)) + 1
    samples = (np.arange(-reach * subpixels, reach * subpixels) + 0.5) / subpixels - 0.5
    if kind == "BOX":
        return float(np.sum(np.abs(samples) < 0.5 * width))
    return float(np.sum(np.where(np.abs(samples) < width, _blackman_harris(samples, width), 0.0)))


def pixel_filtered(supersampled, subpixels, pixel_filter):
    """(H, W, C) image from an (nH, nW, C) one rendered at ``subpixels`` n times the size
    (core.supersample.supersampled_view), filtered with Cycles' ``pixel_filter`` (type, width)."""
    image = np.asarray(supersampled, dtype=np.float64)
    n = int(subpixels)
    rows = pixel_filter_weights(image.shape[0] // n, n, pixel_filter)
    columns = pixel_filter_weights(image.shape[1] // n, n, pixel_filter)
    return np.einsum("ij,jkc,lk->ilc", rows, image, columns).astype(np.float32)
