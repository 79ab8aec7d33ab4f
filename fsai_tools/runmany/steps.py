"""The steps a SPEC may name: one line per step, mapping its name to its fsai command.

Adding a command to run-many is one line here: its click path under ``fsai``, how it is
told where to write (``--out`` or ``--json``), whether that output is a folder or a file,
whether the command writes it atomically itself (else run-many builds it in a temporary
folder and renames it), and whether it can use a GPU.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Step:
    """How run-many calls one fsai command."""

    command: tuple[str, ...]          # click path under the fsai group, e.g. ('train', 'yolo')
    out_option: str = '--out'         # the option that names the output
    kind: str = 'dir'                 # 'dir' (a run folder) or 'file'
    atomic: bool = True               # the command writes its output atomically, with --force
    reads: str = 'dataset'            # 'dataset', or 'recording' (bags, image sets: ingest)
    gpu: bool = False                 # asks for a GPU when the Ray cluster has one
    result_codes: tuple[int, ...] = ()  # exit codes that are results, not failures


STEPS: dict[str, Step] = {
    'ingest': Step(('ingest',), reads='recording'),
    'detect': Step(('detect',), gpu=True),
    'eval-detect': Step(('eval-detect',), atomic=False),
    'eval-depth': Step(('eval-depth',)),
    'eval-slam': Step(('eval-slam',)),
    'eval-keypoints': Step(('eval-keypoints',), atomic=False),
    'fit-curve': Step(('fit-curve',), kind='file', atomic=False),
    'calib-check': Step(('calib-check',), out_option='--json', kind='file', atomic=False,
                        result_codes=(1, 3)),
    'train yolo': Step(('train', 'yolo'), atomic=False, gpu=True),
    'eval-control': Step(('eval-control',)),
}
