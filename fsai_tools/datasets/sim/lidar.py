"""LiDAR ray casting (VLP16 or Pandar40P) against the ground and every cone's true shape.

VLP16: 16 lasers from -15 to +15 deg in 2 deg steps; Pandar40P: its 40 lasers at their
nominal elevations and azimuth offsets. 1800 azimuths a turn (0.2 deg) at 10 Hz, each
azimuth fired at its own time along the car's motion (a rolling sweep, as on the car),
range noise, intensity, ring and time. Points are in the sensor frame at their firing time,
as the sensor's driver publishes them (not deskewed): the VLP16's x to azimuth 0, the
Pandar40P's y to azimuth 0 and x to its right (the Hesai driver frame).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fsai_tools.datasets.decode import CLOUD_DTYPE
from fsai_tools.datasets.sim.scene import SceneCone, ray_hits
from fsai_tools.geometry import invert_T

ELEVATIONS_DEG = np.arange(-15.0, 16.0, 2.0)   # ring 0 is the lowest laser
AZIMUTHS = 1800
SWEEP_S = 0.1
MIN_RANGE, MAX_RANGE = 0.9, 100.0
PACKET_START_CDEG, PACKET_STEP_CDEG = 18000, 20   # --lidar-packets: 180 deg, 0.2 deg a sequence
PANDAR_START_CDEG = 0                             # Pandar40P: from azimuth 0, 0.2 deg a block
MODELS = ('vlp16', 'pandar40p')


@dataclass
class LidarConfig:
    """Noise of the simulated sensor."""

    range_sigma: float = 0.03
    dropout: float = 0.02


class Lidar:
    """Casts sweeps for a scene."""

    def __init__(self, cones: list[SceneCone], T_base_lidar: np.ndarray,
                 cfg: LidarConfig | None = None, packets: bool = False,
                 model: str = 'vlp16') -> None:
        self.cones = cones
        self.T_base_lidar = T_base_lidar
        self.cfg = cfg or LidarConfig()
        self.centres = np.array([c.T_map_cone[:3, 3] for c in cones]) if cones else np.zeros((0, 3))
        self.frames = np.stack([invert_T(c.T_map_cone) for c in cones]) if cones else None
        self.radius = np.array([max(c.model.height, c.model.base_width) for c in cones])
        self.model = model
        if model == 'pandar40p':
            self._pandar()
            return
        self.lasers = 16
        self.ring = np.arange(16)
        self.az_spread = 0.0
        el = np.radians(ELEVATIONS_DEG)
        # clockwise seen from above, as the VLP16 spins
        self.az = -np.arange(AZIMUTHS) * (2 * math.pi / AZIMUTHS) + math.pi
        az = np.broadcast_to(self.az[:, None], (AZIMUTHS, 16))
        if packets:
            # each laser fires at its own azimuth within a VLP-16 firing sequence, as the
            # packet decoders interpolate it (sequence j from 180 deg in 0.2 deg steps)
            from fsai_tools.datasets.packets.velodyne import laser_of_ring, vlp16_azimuth_deg

            az = -np.radians(vlp16_azimuth_deg(np.arange(AZIMUTHS)[:, None],
                                               laser_of_ring(np.arange(16))[None, :],
                                               PACKET_START_CDEG, PACKET_STEP_CDEG))
        self.dirs = np.stack([np.cos(el)[None, :] * np.cos(az), np.cos(el)[None, :] * np.sin(az),
                              np.broadcast_to(np.sin(el)[None, :], (AZIMUTHS, 16))], axis=2)

    def _pandar(self) -> None:
        """The Pandar40P's rays in the Hesai driver frame: block j at azimuth j * 0.2 deg
        (clockwise from +y) plus each laser's azimuth offset, as its packets are decoded."""
        from fsai_tools.datasets.packets.pandar import LASERS, nominal_calibration

        cal = nominal_calibration()
        self.lasers = LASERS
        self.ring = cal.ring.astype(np.int64)          # columns are laser ids 1..40
        self.az_spread = float(np.radians(np.abs(cal.azimuth_deg).max()))
        el = np.radians(cal.elevation_deg)
        block = (PANDAR_START_CDEG + np.arange(AZIMUTHS) * PACKET_STEP_CDEG) / 100.0
        a = np.radians(block[:, None] + cal.azimuth_deg[None, :])          # (A, 40)
        # the REP-103 bearing of block j's column: atan2(cos a, sin a) = 90 deg - a
        self.az = math.pi / 2 - np.radians(block)
        self.dirs = np.stack([np.cos(el)[None, :] * np.sin(a), np.cos(el)[None, :] * np.cos(a),
                              np.broadcast_to(np.sin(el)[None, :], a.shape)], axis=2)

    def sweep(self, poses: np.ndarray, rng: np.random.Generator, brute_force: bool = False
              ) -> np.ndarray:
        """One revolution; ``poses`` holds the (x, y, yaw) of base_link at each azimuth's firing.

        ``brute_force`` tests every ray against every near cone (for checking the azimuth
        window that normally limits the tests).
        """
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        rot_b = np.zeros((AZIMUTHS, 3, 3))
        rot_b[:, 0, 0], rot_b[:, 0, 1], rot_b[:, 1, 0], rot_b[:, 1, 1] = c, -s, s, c
        rot_b[:, 2, 2] = 1.0
        r_map_l = rot_b @ self.T_base_lidar[:3, :3]
        origin = np.einsum('aij,j->ai', rot_b, self.T_base_lidar[:3, 3]) + np.column_stack(
            [poses[:, 0], poses[:, 1], np.zeros(AZIMUTHS)])
        n_l = self.lasers
        d_map = np.einsum('aij,arj->ari', r_map_l, self.dirs)           # (A, lasers, 3)
        rng_m = np.full((AZIMUTHS, n_l), np.inf)
        hit_cone = np.full((AZIMUTHS, n_l), -1)
        with np.errstate(divide='ignore', invalid='ignore'):
            t_ground = np.where(d_map[..., 2] < -1e-6, -origin[:, None, 2] / d_map[..., 2], np.inf)
        rng_m = np.minimum(rng_m, t_ground)
        if self.frames is not None:
            mean_o = origin.mean(axis=0)
            rel = self.centres[:, :2] - mean_o[:2]
            dist = np.hypot(rel[:, 0], rel[:, 1])
            # azimuth in the sensor frame: subtract the sweep's mean heading
            yaw_l = math.atan2(r_map_l[AZIMUTHS // 2, 1, 0], r_map_l[AZIMUTHS // 2, 0, 0])
            for i in np.nonzero(dist < 60.0)[0]:
                half = math.atan2(self.radius[i] + 0.1, max(dist[i] - self.radius[i], 0.3))
                az_c = math.atan2(rel[i, 1], rel[i, 0])
                # column k looks along bearing az[0] - k * step in the sensor frame
                rel_az = (az_c - yaw_l - self.az[0]) % (2 * math.pi)
                k_c = (-rel_az) % (2 * math.pi) / (2 * math.pi / AZIMUTHS)
                span = (half + self.az_spread) / (2 * math.pi / AZIMUTHS) + 4
                cols = np.arange(int(k_c - span), int(k_c + span) + 2) % AZIMUTHS
                if brute_force:
                    cols = np.arange(AZIMUTHS)
                t_cm = self.frames[i]
                o = origin[cols] @ t_cm[:3, :3].T + t_cm[:3, 3]
                d = d_map[cols] @ t_cm[:3, :3].T                         # (C, lasers, 3)
                oo = np.repeat(o, n_l, axis=0)
                t = ray_hits(self.cones[i].model, oo, d.reshape(-1, 3)).reshape(len(cols), n_l)
                closer = t < rng_m[cols]
                rng_m[cols] = np.where(closer, t, rng_m[cols])
                hit_cone[cols] = np.where(closer, i, hit_cone[cols])
        noise = rng.normal(0.0, self.cfg.range_sigma, rng_m.shape)
        keep = np.isfinite(rng_m) & (rng_m > MIN_RANGE) & (rng_m < MAX_RANGE)
        keep &= rng.random(rng_m.shape) >= self.cfg.dropout
        r_noisy = rng_m + noise
        # points in the sensor frame at their own firing time
        p = self.dirs * np.where(keep, r_noisy, 0.0)[..., None]
        out = np.zeros(int(keep.sum()), CLOUD_DTYPE)
        out['x'], out['y'], out['z'] = p[keep, 0], p[keep, 1], p[keep, 2]
        inten = np.where(hit_cone >= 0, 60.0, 8.0) + rng.normal(0, 2.0, rng_m.shape)
        out['intensity'] = np.clip(inten[keep], 0, 255)
        out['ring'] = np.broadcast_to(self.ring, rng_m.shape)[keep]
        out['time'] = np.broadcast_to((np.arange(AZIMUTHS) * SWEEP_S / AZIMUTHS)[:, None],
                                      rng_m.shape)[keep]
        self.last_hit_cone = hit_cone[keep]
        self.last_range = np.where(keep, r_noisy, 0.0)        # (azimuths, rings), 0: no return
        self.last_intensity = np.clip(inten, 0, 255)
        return out
