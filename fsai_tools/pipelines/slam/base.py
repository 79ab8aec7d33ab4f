"""What every SLAM variant takes and gives back (the contract of the registry)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from fsai_tools.pipelines.slam.noise import NoiseModel
from fsai_tools.pipelines.slam.runner import Frame, SlamRun


@dataclass
class RecordedOutput:
    """The car's recorded pose (map frame) and, if it saved one, its cone map."""

    t_ns: np.ndarray          # (N,)
    poses: np.ndarray         # (N, 3) x, y, yaw
    map_xy: np.ndarray        # (n, 2)
    map_cls: list[str]


@dataclass
class SlamInputs:
    """The same inputs for every variant: odometry, cone frames, the start pose, noise."""

    odo_t: np.ndarray                 # (N,) odometry stamps, ns
    odo: np.ndarray                   # (N, 3) dead-reckoned odometry poses (odom frame)
    frames: list[Frame]               # cone observations in base_link, from odo_t[0] on
    pose0: np.ndarray                 # (3,) true map-frame pose at odo_t[0]
    max_range: float = 20.0           # m
    noise: NoiseModel = field(default_factory=NoiseModel)   # odometry, measurement, gates
    bias_states: bool = True          # the EKF's odometry scale and gyro bias states
    latency_ms: float = 0.0
    schedule: str = 'parallel'
    mrpt_timeout_s: float = 300.0
    recorded: RecordedOutput | None = None


@dataclass
class SlamResult:
    """A variant's trajectory and map, both in the map frame."""

    t_ns: np.ndarray                  # (M,) pose stamps, ns
    poses: np.ndarray                 # (M, 3)
    landmarks: np.ndarray             # (n, 2)
    landmark_classes: list[str]
    associations: list[dict[str, Any]]   # per observation: t_ns, obs, landmark, created, true_id
    runtime_s: float
    landmark_cov: np.ndarray | None = None    # (n, 2, 2) where the variant has one
    pose_cov: np.ndarray | None = None        # (M, 3, 3) of ``poses``, for NEES
    confirmed: np.ndarray | None = None       # (n,) bool: landmarks seen twice (None = all)
    run: SlamRun | None = None                # the EKF's full run record
    row_fields: dict[str, Any] = field(default_factory=dict)   # variant-specific row fields


class SlamVariant(Protocol):
    """One registered SLAM variant (frozen dataclasses fit: the attributes are read-only)."""

    @property
    def name(self) -> str:
        """The name eval-slam and --variants use."""
        ...

    @property
    def description(self) -> str:
        """One line for tables and --help."""
        ...

    def run(self, inputs: SlamInputs) -> SlamResult:
        """Run on the inputs; raise VariantUnavailable when it cannot run here."""
        ...
