"""Writes scenes/data/rock.png, the segmented rock of scenes/rock_image.py, reproducibly.

A synthetic 2-D rock made with NumPy alone (PoreSpy's ``blobs`` generator makes the same kind of
image, but brings scikit-image, Numba and more as dependencies): white noise from a seeded
generator, smoothed by a Gaussian filter applied in Fourier space (so the field, and the image,
are periodic along both axes, as the scene's flow is), thresholded at the quantile that leaves the
target porosity. Solid (grains) is white (255), pore black (0); row 0 is the top of the rock.
The thresholded field keeps some features thinner than 3 pixels: the scene's cleaning reports
them.

    python scenes/data/make_rock.py      # rewrites scenes/data/rock.png
"""

from pathlib import Path

import imageio.v3 as iio
import numpy as np

WIDTH, HEIGHT = 192, 96  # pixels (columns = nx, rows = ny)
CORRELATION = 3.0  # standard deviation of the Gaussian filter [pixels]
POROSITY = 0.65  # pore fraction of the thresholded image
SEED = 3  # of the seeds 1-5 at these settings, one whose pore space spans x, with some isolated pores


def rock(width: int = WIDTH, height: int = HEIGHT, correlation: float = CORRELATION, porosity: float = POROSITY,
         seed: int = SEED) -> np.ndarray:
    """(height, width) uint8 image: 255 solid, 0 pore."""
    noise = np.random.default_rng(seed).standard_normal((height, width))
    ky = np.fft.fftfreq(height)[:, None]
    kx = np.fft.fftfreq(width)[None, :]
    kernel = np.exp(-2.0 * (np.pi * correlation) ** 2 * (kx**2 + ky**2))  # Fourier transform of the Gaussian
    field = np.real(np.fft.ifft2(np.fft.fft2(noise) * kernel))
    solid = field > np.quantile(field, porosity)
    return np.where(solid, 255, 0).astype(np.uint8)


if __name__ == "__main__":
    out = Path(__file__).with_name("rock.png")
    iio.imwrite(out, rock())
    print(f"wrote {out}")
