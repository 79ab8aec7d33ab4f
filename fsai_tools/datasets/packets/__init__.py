"""Raw LiDAR packets into sweeps: Velodyne (through velodyne-decoder) and Hesai Pandar40P.

A decoder takes the deserialized scan messages of one topic and returns :class:`Sweep`
objects: points in :data:`~fsai_tools.datasets.decode.SWEEP_DTYPE`, in the frame the sensor's
own ROS driver publishes (the ``frame_id`` of the packet topic, so a recording's
``/tf_static`` applies unchanged; :data:`CLOUD_FRAMES`), ``time`` in seconds after
``stamp_ns``. Sweeps are cut as
the drivers cut them: a scan message that holds a whole turn is one sweep; packets streamed
a few at a time are cut where the azimuth wraps.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fsai_tools.errors import FsaiError

VELODYNE_SCAN = 'velodyne_msgs/msg/VelodyneScan'
PANDAR_SCAN = 'pandar_msgs/msg/PandarScan'
PACKET_TYPES = (VELODYNE_SCAN, PANDAR_SCAN)
FULL_TURN_DEG = 300.0   # a message whose packets cover more than this is one sweep

# dataset.json ``cloud_frame``: the convention of the stored clouds, per source
VELODYNE_FRAME = 'velodyne-driver'    # x to azimuth 0, y left (velodyne_pointcloud, nebula)
HESAI_FRAME = 'hesai-driver'          # y to azimuth 0, x to its right (Hesai SDK, nebula)
POINTCLOUD_FRAME = 'as-recorded'      # PointCloud2 clouds, kept as their driver published them
OLD_HESAI_FRAME = 'fsai-old-hesai'    # Pandar sweeps decoded before cloud_frame: x to azimuth 0
CLOUD_FRAMES = {
    VELODYNE_FRAME: 'Velodyne packets: x to azimuth 0, y left, z up (velodyne_pointcloud, nebula)',
    HESAI_FRAME: 'Hesai packets: y to azimuth 0, x to its right, z up (Hesai SDK, nebula)',
    POINTCLOUD_FRAME: 'PointCloud2 clouds as their driver published them',
    OLD_HESAI_FRAME: ("Hesai packets decoded by an fsai before the Hesai driver frame: x to "
                      "azimuth 0, 90 deg about z from the driver's frame"),
}


class PacketError(FsaiError):
    """Packets, a calibration or a model name that cannot be decoded."""


@dataclass
class Sweep:
    """One decoded revolution."""

    stamp_ns: int
    points: np.ndarray
    frame_id: str


@dataclass
class PacketStats:
    """Packets decoded and bad packets skipped (with ``skip_bad``)."""

    packets: int = 0
    bad_packets: int = 0
    examples: list[str] = field(default_factory=list)

    def bad(self, text: str, skip_bad: bool) -> None:
        """Count a bad packet (a few kept as examples); refused unless ``skip_bad``."""
        self.bad_packets += 1
        if len(self.examples) < 5:
            self.examples.append(text)
        if not skip_bad:
            msg = f'{text}; pass --skip-bad to count and skip bad packets'
            raise PacketError(msg)


def stamp_s(stamp: object) -> float:
    """A ROS 2 (or ROS 1) time as float seconds."""
    sec = getattr(stamp, 'sec', None)
    if sec is None:
        return stamp.secs + stamp.nsecs * 1e-9
    return sec + stamp.nanosec * 1e-9


def stamp_ns(stamp: object) -> int:
    """A ROS 2 (or ROS 1) time as integer nanoseconds."""
    sec = getattr(stamp, 'sec', None)
    if sec is None:
        return int(stamp.secs) * 1_000_000_000 + int(stamp.nsecs)
    return int(sec) * 1_000_000_000 + int(stamp.nanosec)


def azimuth_span_deg(azimuths_cdeg: np.ndarray) -> float:
    """Degrees turned through a sequence of block azimuths (0.01 deg units, wrapping)."""
    a = np.asarray(azimuths_cdeg, dtype=np.int64)
    if len(a) < 2:
        return 0.0
    return float(np.sum(np.diff(a) % 36000)) / 100.0


def frame_of(msgtype: str | None) -> str:
    """The ``cloud_frame`` of clouds from a LiDAR topic of this message type."""
    return {VELODYNE_SCAN: VELODYNE_FRAME, PANDAR_SCAN: HESAI_FRAME}.get(msgtype or '',
                                                                         POINTCLOUD_FRAME)


def make_decoder(msgtype: str, topic: str, calibration: Path | None = None,
                 model: str | None = None, skip_bad: bool = False) -> object:
    """The decoder for a packet message type (``feed(msg)`` and ``finish()`` give sweeps)."""
    if msgtype == VELODYNE_SCAN:
        from fsai_tools.datasets.packets.velodyne import VelodyneDecoder

        return VelodyneDecoder(topic, calibration, model, skip_bad)
    if msgtype == PANDAR_SCAN:
        from fsai_tools.datasets.packets.pandar import PandarDecoder

        if model is not None and model.lower() not in ('pandar40p', 'pandar40'):
            msg = f'--lidar-model {model}: {topic} carries Hesai packets; only Pandar40P is decoded'
            raise PacketError(msg)
        if calibration is None:
            msg = (f'{topic}: Pandar40P packets need the sensor\'s angle-correction CSV; pass '
                   '--lidar-calibration FILE (columns Laser id, Elevation, Azimuth)')
            raise PacketError(msg)
        return PandarDecoder(topic, calibration, skip_bad)
    msg = (f'{topic}: {msgtype} is not a LiDAR packet type this fsai decodes '
           f'({", ".join(PACKET_TYPES)})')
    raise PacketError(msg)
