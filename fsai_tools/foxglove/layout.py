"""The Foxglove layout written beside the MCAP (``FILE.layout.json``), in the JSON the app
exports and imports (Layouts > Import from file): a 3D panel following ``base_link`` with the
scene, cloud and trajectory channels, the left image with its annotation channels, and a plot
of each depth tier's per-frame error. It names only channels the file has."""

from __future__ import annotations

from typing import Any

SCENE_SCHEMAS = ('foxglove.SceneUpdate', 'foxglove.PointCloud', 'foxglove.PosesInFrame')
ERROR_FIELD = 'avg_error_pct'


def layout(topics: dict[str, str], image_topic: str | None, calibration_topic: str | None,
           error_topics: dict[str, str]) -> dict[str, Any]:
    """The layout for a file whose channels are ``topics`` (topic -> schema name);
    ``error_topics`` maps each per-frame error channel to its plot label."""
    scene = {t: {'visible': True} for t, s in sorted(topics.items()) if s in SCENE_SCHEMAS}
    config: dict[str, Any] = {
        '3D!fsai': {
            'followTf': 'base_link', 'followMode': 'follow-pose',
            'cameraState': {'distance': 35.0, 'perspective': True, 'phi': 50.0,
                            'thetaOffset': 0.0, 'target': [0, 0, 0],
                            'targetOffset': [8.0, 0.0, 0.0],
                            'targetOrientation': [0, 0, 0, 1], 'fovy': 45, 'near': 0.5,
                            'far': 5000},
            'scene': {}, 'transforms': {}, 'layers': {}, 'topics': scene,
            'imageMode': {}},
    }
    panes: list[str] = ['3D!fsai']
    if image_topic is not None and image_topic in topics:
        ann = {t: {'visible': True} for t, s in sorted(topics.items())
               if s == 'foxglove.ImageAnnotations'}
        mode: dict[str, Any] = {'imageTopic': image_topic, 'annotations': ann}
        if calibration_topic is not None and calibration_topic in topics:
            mode['calibrationTopic'] = calibration_topic
        config['Image!fsai'] = {'imageMode': mode, 'cameraState': {}, 'scene': {},
                                'topics': {}, 'layers': {}, 'transforms': {}}
        panes.append('Image!fsai')
    series = [{'value': f'{t}.{ERROR_FIELD}', 'enabled': True, 'timestampMethod': 'receiveTime',
               'label': label} for t, label in error_topics.items() if t in topics]
    if series:
        config['Plot!fsai'] = {'paths': series, 'showLegend': True, 'legendDisplay': 'floating',
                               'showXAxisLabels': True, 'showYAxisLabels': True,
                               'isSynced': True, 'xAxisVal': 'timestamp',
                               'title': 'range error per frame (%)'}
        panes.append('Plot!fsai')
    tree: Any = panes[0]
    if len(panes) == 2:
        tree = {'first': panes[0], 'second': panes[1], 'direction': 'row',
                'splitPercentage': 55}
    elif len(panes) == 3:
        tree = {'first': panes[0], 'direction': 'row', 'splitPercentage': 55,
                'second': {'first': panes[1], 'second': panes[2], 'direction': 'column',
                           'splitPercentage': 60}}
    return {'configById': config, 'globalVariables': {}, 'userNodes': {},
            'playbackConfig': {'speed': 1.0}, 'layout': tree}


def named_topics(doc: Any) -> set[str]:
    """Every channel a layout names (its topics' keys and message paths' topics)."""
    found: set[str] = set()

    def walk(node: Any, key: str | None = None) -> None:
        if isinstance(node, dict):
            for k, v in node.items():
                if isinstance(k, str) and k.startswith('/'):
                    found.add(k)
                walk(v, k)
        elif isinstance(node, list):
            for v in node:
                walk(v, key)
        elif isinstance(node, str) and node.startswith('/'):
            found.add(node.split('.')[0] if key == 'value' else node)

    walk(doc)
    return found
