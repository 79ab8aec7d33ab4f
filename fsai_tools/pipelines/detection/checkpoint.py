"""Loading YOLOv5 weights safely.

- The toolkit's own checkpoints hold a state_dict and are read with
  ``torch.load(..., weights_only=True)``.
- An original YOLOv5 ``.pt`` is a pickle of whole modules (``models.yolo.DetectionModel``,
  ``models.common.Conv``, ..., torch.nn layers) under ``model`` / ``ema``, in fp16. It is read
  by an unpickler that maps exactly those names to inert stand-ins (plain attribute bags that
  run no code), builds tensors with torch's own rebuild functions, and refuses any other
  global. The weights are then collected from the stand-ins' parameter and buffer dicts.
"""

from __future__ import annotations

import collections
import pickle
from pathlib import Path
from typing import IO, Any, NoReturn

import torch

from fsai_tools.errors import FsaiError
from fsai_tools.pipelines.detection.yolo import YOLOv5


class CheckpointError(FsaiError):
    """A checkpoint that cannot or must not be loaded."""


class _Inert:
    """Stands in for a pickled module class: keeps its state, runs nothing."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        pass

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, dict):
            self.__dict__.update(state)

    def __reduce__(self) -> NoReturn:  # never re-pickled
        raise CheckpointError('stand-ins cannot be pickled')


ORIGINAL_CLASSES = {
    ('models.yolo', 'DetectionModel'), ('models.yolo', 'Model'), ('models.yolo', 'Detect'),
    ('models.common', 'Conv'), ('models.common', 'C3'), ('models.common', 'Bottleneck'),
    ('models.common', 'SPPF'), ('models.common', 'SPP'), ('models.common', 'Concat'),
    ('models.common', 'Focus'),
}
TORCH_MODULES = {
    'torch.nn.modules.conv': {'Conv2d'}, 'torch.nn.modules.batchnorm': {'BatchNorm2d'},
    'torch.nn.modules.activation': {'SiLU', 'LeakyReLU', 'Hardswish', 'ReLU'},
    'torch.nn.modules.container': {'Sequential', 'ModuleList'},
    'torch.nn.modules.pooling': {'MaxPool2d'}, 'torch.nn.modules.upsampling': {'Upsample'},
    'torch.nn.modules.linear': {'Identity'},
}
SAFE_FUNCTIONS = {
    ('torch._utils', '_rebuild_tensor_v2'): torch._utils._rebuild_tensor_v2,  # noqa: SLF001
    ('torch._utils', '_rebuild_parameter'): torch._utils._rebuild_parameter,  # noqa: SLF001
    ('collections', 'OrderedDict'): collections.OrderedDict,
    ('torch', 'HalfStorage'): torch.HalfStorage, ('torch', 'FloatStorage'): torch.FloatStorage,
    ('torch', 'float16'): torch.float16, ('torch', 'float32'): torch.float32,
    ('builtins', 'set'): set, ('__builtin__', 'set'): set,
}


class _Unpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in SAFE_FUNCTIONS:
            return SAFE_FUNCTIONS[(module, name)]
        if (module, name) in ORIGINAL_CLASSES or name in TORCH_MODULES.get(module, ()):
            return type(name, (_Inert,), {'_fsai_stand_in': f'{module}.{name}'})
        msg = (f'checkpoint names {module}.{name}, which a YOLOv5 checkpoint does not hold; '
               'refused (loading it could run code)')
        raise CheckpointError(msg)


class _PickleModule:
    """What torch.load needs of a pickle module: the restricted Unpickler."""

    Unpickler = _Unpickler
    __name__ = 'fsai_restricted_pickle'

    @staticmethod
    def load(f: IO[bytes], **kw: Any) -> Any:  # pragma: no cover - torch calls Unpickler directly
        return _Unpickler(f, **kw).load()


def _collect(obj: Any, prefix: str, out: dict[str, torch.Tensor]) -> None:
    d = getattr(obj, '__dict__', {})
    for key in ('_parameters', '_buffers'):
        for name, t in (d.get(key) or {}).items():
            if t is not None and name not in d.get('_non_persistent_buffers_set', set()):
                out[f'{prefix}{name}'] = t.detach().float() if t.is_floating_point() else t
    for name, child in (d.get('_modules') or {}).items():
        if child is not None:
            _collect(child, f'{prefix}{name}.', out)


def read_original(path: Path) -> dict[str, torch.Tensor]:
    """The state_dict of an original YOLOv5 checkpoint (EMA when present, else model)."""
    try:
        ckpt = torch.load(path, map_location='cpu', pickle_module=_PickleModule,
                          weights_only=False)
    except CheckpointError as err:
        raise CheckpointError(f'{path}: {err}') from None
    except Exception as err:  # noqa: BLE001 - a corrupt file
        raise CheckpointError(f'{path}: not a readable checkpoint ({type(err).__name__}: {err})') from None
    if not isinstance(ckpt, dict) or not (ckpt.get('ema') or ckpt.get('model')):
        raise CheckpointError(f'{path}: no model or ema in the checkpoint')
    model = ckpt.get('ema') or ckpt['model']
    sd: dict[str, torch.Tensor] = {}
    _collect(model, '', sd)
    return sd


def read_state_dict(path: Path) -> tuple[dict[str, torch.Tensor], dict[str, Any], int, str]:
    """The state_dict, metadata, class count and size (n or s) of a toolkit or original
    YOLOv5 checkpoint."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f'{path}: no such weights file')
    meta: dict[str, Any] = {}
    try:
        ckpt = torch.load(path, map_location='cpu', weights_only=True)
        if not isinstance(ckpt, dict) or 'state_dict' not in ckpt:
            raise CheckpointError(f'{path}: a weights-only file without state_dict')
        sd, meta = ckpt['state_dict'], {k: v for k, v in ckpt.items() if k != 'state_dict'}
    except CheckpointError:
        raise
    except Exception:  # noqa: BLE001 - not a weights-only file: try the original layout
        sd = read_original(path)
        meta = {'source': 'original YOLOv5 checkpoint'}
    head = sd.get('model.24.m.0.weight')
    first = sd.get('model.0.conv.weight')
    if head is None or first is None:
        raise CheckpointError(f'{path}: not a YOLOv5 (v6 layout) state_dict')
    nc = head.shape[0] // 3 - 5
    size = {16: 'n', 32: 's'}.get(first.shape[0])
    if size is None:
        raise CheckpointError(f'{path}: YOLOv5 width {first.shape[0]} is not n or s')
    return sd, meta, nc, size


def load_weights(path: Path) -> tuple[YOLOv5, dict[str, Any]]:
    """A YOLOv5 with the weights of a toolkit or original checkpoint."""
    path = Path(path)
    sd, meta, nc, size = read_state_dict(path)
    model = YOLOv5(nc, size)
    missing, unexpected = model.load_state_dict(sd, strict=False)
    if missing or unexpected:
        raise CheckpointError(f'{path}: does not match YOLOv5{size} with {nc} classes '
                              f'(missing {missing[:3]}, unexpected {unexpected[:3]})')
    meta.update(nc=nc, size=size)
    return model.eval(), meta


def transfer_weights(path: Path, nc: int) -> tuple[YOLOv5, dict[str, Any], str]:
    """A YOLOv5 of ``nc`` classes starting from any YOLOv5 checkpoint of the same size: every
    tensor whose name and shape match is loaded (backbone and neck, and the head too when the
    class counts agree); the rest keep their fresh initialisation. Returns the model, the
    checkpoint's metadata and a one-line account of what was loaded and reset."""
    path = Path(path)
    sd, meta, nc_ck, size = read_state_dict(path)
    model = YOLOv5(nc, size)
    own = model.state_dict()
    loaded = {k: v for k, v in sd.items() if k in own and own[k].shape == v.shape}
    reset = sorted(k for k in own if k not in loaded)
    own.update({k: v.to(own[k].dtype) for k, v in loaded.items()})
    model.load_state_dict(own)
    meta.update(nc=nc_ck, size=size)
    heads = sorted({k.rsplit('.', 1)[0] for k in reset})
    msg = (f'{path}: YOLOv5{size} with {nc_ck} classes; loaded {len(loaded)} of {len(own)} '
           f'tensors' + (f', reset {len(reset)} ({", ".join(heads)}: the Detect head rebuilt '
                         f'for {nc} classes)' if reset else ''))
    return model, meta, msg


def save_weights(model: YOLOv5, path: Path, **meta: Any) -> None:
    """The toolkit's checkpoint: a state_dict and plain metadata (loads weights-only)."""
    torch.save({'state_dict': model.state_dict(), 'nc': model.nc, 'size': model.size, **meta},
               path)
