"""Reading images between pixels, and the tag textures as the optics blur them.

:func:`bilinear` is the one image read of the photometric stage (a single
``cv2.remap`` over all samples); :func:`blurred_colors` is the expected
appearance of a face under a Gaussian point spread (anisotropic once pulled
back onto a tilted face).
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["BLUR_SIGMAS", "bilinear", "blurred_colors"]

#: The expected colors' blur kernels reach this many standard deviations (and are renormalized).
BLUR_SIGMAS = 3.0


def bilinear(image: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Bilinear reads of an image (``cv2.remap``, edges replicated).

    Parameters
    ----------
    image : ndarray, shape (H, W), float32
    points : ndarray, shape (M, 2)
        Pixel positions ``(x, y)``.

    Returns
    -------
    values : ndarray, shape (M,), float32
    """
    # cv2.remap takes maps of fewer than 2^15 rows and columns: the points go in rows of 4096.
    n = len(points)
    grid = np.zeros((-(-n // 4096) * 4096, 2), np.float32)
    grid[:n] = points
    out = cv2.remap(image, grid.reshape(-1, 4096, 2), None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(-1)[:n]


def blurred_colors(texture: np.ndarray, ppm: float, face_mm: np.ndarray, cov_mm: np.ndarray) -> np.ndarray:
    """The face texture seen through a Gaussian point spread, sampled at ``face_mm``.

    The image's point spread, pulled back onto the face through the face's
    local affine map to the image, is an anisotropic Gaussian of covariance
    ``cov_mm``. It is applied as two 1-D Gaussians (the decomposition of
    Geusebroek et al., "Fast anisotropic Gauss filtering", 2003): one along
    the texture's rows over the whole texture (``cv2.sepFilter2D``), then
    one along the sheared direction ``(c / b, 1)`` evaluated only at the
    samples, from bilinear reads of the first (``cv2.remap``). With
    ``cov = [[a, c], [c, b]]``: ``b`` along the shear, ``a - c^2 / b`` along
    the rows. A full 2-D filter of the texture costs several times more and
    is only ever read at the samples.

    Parameters
    ----------
    texture : ndarray, shape (T, T), float32 in [0, 1]
    ppm : float
        Texture pixels per mm.
    face_mm : ndarray, shape (N, 2)
        Positions along ``u`` and ``v`` from the face's top-left corner, mm.
    cov_mm : ndarray, shape (2, 2)
        In texels at least one texel in every direction
        (``ExpectedColors.colors`` picks ``ppm`` so).

    Returns
    -------
    colors : ndarray, shape (N,), in [0, 1]
    """
    (a, c), (_, b) = cov_mm * ppm**2
    shear, var_rows = c / b, a - c * c / b
    def taps(var):
        r = int(np.ceil(BLUR_SIGMAS * np.sqrt(var)))
        k = np.arange(-r, r + 1.0)
        w = np.exp(-0.5 * k * k / var)
        return k, w / w.sum()
    _, w_rows = taps(var_rows)
    rows = cv2.sepFilter2D(texture, cv2.CV_32F, w_rows.astype(np.float32), np.ones(1, np.float32),
                           borderType=cv2.BORDER_REPLICATE)
    k, w = taps(b)
    p = face_mm * ppm - 0.5
    at = (p[:, None, :] + k[None, :, None] * np.array([shear, 1.0])).astype(np.float32)
    return bilinear(rows, at.reshape(-1, 2)).reshape(len(p), -1).astype(np.float64) @ w
