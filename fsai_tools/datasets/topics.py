"""Choosing which topic plays which role, by message type and name."""

from __future__ import annotations

from dataclasses import dataclass, field

from fsai_tools.datasets import msgtypes as mt
from fsai_tools.datasets.bags import BagError, TopicInfo

IMAGE_TYPES = (mt.IMAGE, mt.COMPRESSED)
LIDAR_PACKETS = (mt.VELODYNE_SCAN, mt.PANDAR_SCAN)
TRUTH_WORDS = ('ground_truth', 'testing_only', 'groundtruth', '/gt/', 'truth')
STACK_POSE_WORDS = ('slam', 'localization', 'localisation', 'ekf', 'estimate')


@dataclass
class TopicPlan:
    """The topics used for each role (None when absent)."""

    left: str | None = None
    right: str | None = None
    left_info: str | None = None
    right_info: str | None = None
    lidar: str | None = None
    odom: str | None = None
    truth_pose: str | None = None
    truth_map: str | None = None
    truth_cones: str | None = None
    labels: str | None = None
    navsat: str | None = None
    imu: str | None = None
    tf_static: str | None = None
    stack_cones: list[str] = field(default_factory=list)
    stack_map: str | None = None
    stack_pose: str | None = None

    def topics(self) -> list[str]:
        """All topics to read."""
        out = [v for k, v in vars(self).items() if isinstance(v, str)]
        return out + list(self.stack_cones)

    def describe(self) -> dict[str, object]:
        """Role to topic, for dataset.json and the summary."""
        return {k: v for k, v in vars(self).items() if v}


def _of(topics: dict[str, TopicInfo], *types: str) -> list[str]:
    return [n for n, t in topics.items() if t.msgtype in types]


def _pick(cands: list[str], prefer: tuple[str, ...]) -> str | None:
    for word in prefer:
        hits = [c for c in cands if word in c.lower()]
        if hits:
            return sorted(hits, key=len)[0]
    return None


def _is_truth(name: str) -> bool:
    return any(w in name.lower() for w in TRUTH_WORDS)


def _named(topics: dict[str, TopicInfo], name: str | None, role: str, types: tuple[str, ...]
           ) -> str | None:
    if name is None:
        return None
    if name not in topics:
        have = ', '.join(_of(topics, *types)) or 'none'
        msg = f'topic {name} (--{role}) is not in the bag; topics of that kind: {have}'
        raise BagError(msg)
    if topics[name].msgtype not in types:
        msg = f'topic {name} (--{role}) is {topics[name].msgtype}, expected {" or ".join(types)}'
        raise BagError(msg)
    return name


def plan_topics(topics: dict[str, TopicInfo], overrides: dict[str, str | None]) -> TopicPlan:
    """Pick topics for each role; ``overrides`` maps role to a topic the user named."""
    p = TopicPlan()
    images = _of(topics, *IMAGE_TYPES)
    p.left = _named(topics, overrides.get('left'), 'left', IMAGE_TYPES)
    if p.left is None:
        left = [i for i in images if 'left' in i.lower()]
        p.left = (_pick(left, ('rect', 'color', 'compressed', '')) if left
                  else images[0] if len(images) == 1 else None)
        if p.left is None and len(images) > 1:
            msg = f'several image topics ({", ".join(images)}) and none named "left"; pass --left'
            raise BagError(msg)
    p.right = _named(topics, overrides.get('right'), 'right', IMAGE_TYPES)
    if p.right is None:
        right = [i for i in images if 'right' in i.lower() and i != p.left]
        same_kind = ([r for r in right if topics[r].msgtype == topics[p.left].msgtype]
                     if p.left else [])
        p.right = _pick(same_kind or right, ('rect', 'color', 'compressed', ''))
    infos = _of(topics, mt.CAMERA_INFO)
    for side in ('left', 'right'):
        img = getattr(p, side)
        cand = [i for i in infos if img and i.rsplit('/', 1)[0] == img.rsplit('/', 1)[0]]
        cand = cand or [i for i in infos if side in i.lower()]
        if side == 'left' and not cand and len(infos) == 1:
            cand = infos
        setattr(p, f'{side}_info', _pick(cand, ('',)))
    # a driver's clouds first; raw packets (decoded at ingest) when there are none
    clouds = _of(topics, mt.CLOUD) or _of(topics, *LIDAR_PACKETS)
    p.lidar = _named(topics, overrides.get('lidar'), 'lidar', (mt.CLOUD, *LIDAR_PACKETS))
    if p.lidar is None and clouds:
        p.lidar = _pick(clouds, ('velodyne', 'lidar', 'points', 'packets', '')) or clouds[0]
    odoms = _of(topics, mt.ODOMETRY)
    p.odom = _named(topics, overrides.get('odom'), 'odom', (mt.ODOMETRY,))
    plain = [o for o in odoms if not _is_truth(o)
             and not any(w in o.lower() for w in STACK_POSE_WORDS)]
    if p.odom is None and plain:
        p.odom = _pick(plain, ('odom', '')) or plain[0]
    p.truth_pose = _named(topics, overrides.get('truth_pose'), 'truth-pose',
                          (mt.ODOMETRY, mt.CAR_STATE))
    if p.truth_pose is None:
        truth = [o for o in odoms if _is_truth(o)] + [s for s in _of(topics, mt.CAR_STATE)
                                                      if _is_truth(s)]
        p.truth_pose = _pick(truth, ('odom', 'state', ''))
    stack_poses = [o for o in _of(topics, mt.ODOMETRY, mt.POSE_STAMPED, mt.POSE_COV_STAMPED)
                   if not _is_truth(o) and o != p.odom]
    p.stack_pose = _pick(stack_poses, STACK_POSE_WORDS + ('pose', ''))
    cones = _of(topics, mt.CONE_ARRAY)
    p.truth_map = _pick([c for c in cones if _is_truth(c)], ('track', 'map'))
    p.truth_cones = _pick([c for c in cones if _is_truth(c) and c != p.truth_map], ('cones',))
    if p.truth_map is None:
        p.truth_map = _pick(_of(topics, mt.FSDS_TRACK), ('',))
    stack = [c for c in cones if not _is_truth(c)]
    p.stack_map = _pick(stack, ('map', 'track'))
    p.stack_cones = [c for c in stack if c != p.stack_map]
    p.labels = _pick(_of(topics, mt.LABEL_ARRAY), ('',))
    p.navsat = _pick(_of(topics, mt.NAVSAT), ('fix', 'gps', 'gnss', ''))
    p.imu = _pick(_of(topics, mt.IMU), ('ins', 'ekf', 'imu', '')) if p.navsat else None
    tfs = [t for t in _of(topics, mt.TF) if t.endswith('tf_static')]
    p.tf_static = tfs[0] if tfs else None
    return p
