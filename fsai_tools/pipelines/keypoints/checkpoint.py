"""RekTNet weights: the toolkit's file (a state_dict and plain metadata) or MIT's checkpoint
(``{'epoch', 'model': state_dict, 'optimizer'}``); both read with ``weights_only=True``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from fsai_tools.errors import FsaiError
from fsai_tools.pipelines.keypoints.rektnet import RekTNet


class KeypointError(FsaiError):
    """RekTNet weights or keypoint training data that cannot be used."""


def save_weights(model: RekTNet, path: Path, **meta: Any) -> None:
    """A state_dict and plain metadata (loads weights-only)."""
    torch.save({'state_dict': model.state_dict(), 'arch': 'rektnet', **meta}, path)


def load_weights(path: Path) -> tuple[RekTNet, dict[str, Any]]:
    """A RekTNet with the weights of a toolkit or MIT checkpoint, and the file's metadata."""
    path = Path(path)
    if not path.is_file():
        raise KeypointError(f'{path}: no such RekTNet weights file')
    try:
        ck = torch.load(path, map_location='cpu', weights_only=True)
    except Exception as err:  # noqa: BLE001 - name the file, never unpickle code
        raise KeypointError(f'{path}: not a weights-only torch file ({type(err).__name__}); '
                            'RekTNet weights are a state_dict') from None
    if not isinstance(ck, dict):
        raise KeypointError(f'{path}: expected a dict with a RekTNet state_dict')
    sd = ck.get('state_dict', ck.get('model'))
    if not isinstance(sd, dict) or 'out.weight' not in sd or 'res4.conv1.weight' not in sd:
        if 'model.24.m.0.weight' in (sd or {}):
            raise KeypointError(f'{path}: these are YOLOv5 weights; --keypoints takes RekTNet '
                                'weights (fsai train rektnet)')
        raise KeypointError(f'{path}: not a RekTNet state_dict (no out.weight / res4.*)')
    model = RekTNet(int(sd['out.weight'].shape[0]))
    try:
        model.load_state_dict(sd)
    except RuntimeError as err:
        msg = f'{path}: RekTNet weights do not fit: {str(err).splitlines()[0]}'
        raise KeypointError(msg) from None
    meta = {k: v for k, v in ck.items() if k not in ('state_dict', 'model', 'optimizer')}
    return model.eval(), meta
