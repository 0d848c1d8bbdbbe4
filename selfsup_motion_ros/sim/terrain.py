"""The ground: a smooth height field z = h(x, y) in map (gentle slopes plus small bumps) and ray intersection.

h is a sum of sinusoids, so height and gradient are analytic and rays are intersected by Newton's method started
from the tangent plane under the ray origin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from selfsup_motion_ros.sim.config import WorldConfig

_HIT_TOLERANCE = 0.02  # m per 50 m of distance: residual height above which a ray misses the ground


@dataclass(frozen=True)
class Terrain:
    """h(x, y) = sum_k a_k sin(w_k . (x, y) + phi_k).

    Attributes:
        amplitudes: (K,) [m]; wave_vectors: (K, 2) [rad/m]; phases: (K,) [rad].
    """

    amplitudes: np.ndarray
    wave_vectors: np.ndarray
    phases: np.ndarray

    @staticmethod
    def generate(world: WorldConfig, rng: np.random.Generator) -> Terrain:
        """Two long slopes (``terrain_amplitude`` over ``terrain_wavelength``) and three short bumps."""
        long_k = 2 * np.pi / world.terrain_wavelength * rng.uniform(0.7, 1.3, size=2)
        bump_k = 2 * np.pi / world.bump_wavelength * rng.uniform(0.7, 1.3, size=3)
        angles = rng.uniform(0, 2 * np.pi, size=5)
        k = np.r_[long_k, bump_k]
        wave_vectors = np.stack([k * np.cos(angles), k * np.sin(angles)], axis=1)
        amplitudes = np.r_[world.terrain_amplitude * np.array([1.0, 0.5]), world.bump_amplitude * np.ones(3) / 1.7]
        return Terrain(amplitudes=amplitudes, wave_vectors=wave_vectors, phases=rng.uniform(0, 2 * np.pi, size=5))

    def long_waves(self, *, min_wavelength: float = 20.0) -> Terrain:
        """The terrain without its short bumps: what a camera needs (a few cm of unevenness seen at grazing angles
        only makes the hit point jump between neighbouring pixels)."""
        keep = 2 * np.pi / np.linalg.norm(self.wave_vectors, axis=1) >= min_wavelength
        return Terrain(amplitudes=self.amplitudes[keep], wave_vectors=self.wave_vectors[keep], phases=self.phases[keep])

    def _arg(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(..., K) phase of every term at map x, y."""
        return (np.multiply.outer(x, self.wave_vectors[:, 0]) + np.multiply.outer(y, self.wave_vectors[:, 1])
                + self.phases)

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Ground height [m] at map x, y (any equal shapes)."""
        return np.sin(self._arg(np.asarray(x, float), np.asarray(y, float))) @ self.amplitudes

    def gradient(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(..., 2) dh/dx, dh/dy at map x, y."""
        c = np.cos(self._arg(np.asarray(x, float), np.asarray(y, float))) * self.amplitudes
        return c @ self.wave_vectors

    def intersect(self, origin: np.ndarray, dirs: np.ndarray, *, max_t: float, steps: int = 2,
                  tolerance: float = _HIT_TOLERANCE) -> np.ndarray:
        """Distance along each ray to the ground.

        Args:
            origin: (3,) common ray origin in map [m], above the ground.
            dirs: (N, 3) ray directions in map; the distance is in units of their length.
            max_t: rays hitting farther than this [m] (or not at all) get inf.
            steps: Newton iterations after the tangent-plane start (grazing rays far away need more).
            tolerance: residual height [m per 50 m of distance] above which a ray counts as missing the ground
                (not converged); a camera can accept a loose fit where a LiDAR return must be exact.

        Returns:
            (N,) float64 distance [m], inf where there is no hit.
        """
        o = np.asarray(origin, dtype=np.float64)
        h0 = float(self.height(o[0], o[1]))
        g0 = self.gradient(o[0], o[1])
        denom = dirs[:, :2] @ g0 - dirs[:, 2]
        down = denom > 1e-4
        t = np.full(len(dirs), np.inf)
        d = dirs[down].astype(np.float32)
        f32 = np.float32
        # Along a ray the phase of term k is phase0_k + t * (w_k . d): float32 is exact enough relative to the origin.
        # Terms are rows (K, n), so that every operation runs along the rays.
        phase0 = np.mod(self.wave_vectors @ o[:2] + self.phases, 2 * np.pi).astype(f32)[:, None]
        kd = self.wave_vectors.astype(f32) @ d[:, :2].T  # (K, n)
        amp = self.amplitudes.astype(f32)
        akd = kd * amp[:, None]
        oz, dz = f32(o[2]), d[:, 2]
        tt = np.clip((o[2] - h0) / denom[down], 0.0, 2 * max_t).astype(f32)
        for _ in range(steps):
            arg = phase0 + tt * kd
            f = oz + tt * dz - amp @ np.sin(arg)
            df = dz - (np.cos(arg) * akd).sum(axis=0)
            tt = np.clip(tt - f / np.where(np.abs(df) > 1e-6, df, f32(-1e-6)), 0.0, 2 * max_t)
        residual = np.abs(oz + tt * dz - amp @ np.sin(phase0 + tt * kd))
        ok = (residual < tolerance * (1.0 + tt / 50.0)) & (tt > 0) & (tt <= max_t)
        t[np.flatnonzero(down)[ok]] = tt[ok]
        return t
