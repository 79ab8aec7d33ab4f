"""Which precision training runs in: bfloat16 only where the device runs it natively.

On a CPU without AVX512-BF16 or AMX (most team laptops: AVX2), torch emulates bfloat16
autocast and a training step is several times *slower* than fp32; ``auto`` (the default)
picks fp32 there. On a CPU with those instructions the choice is confirmed by a short
measured micro-benchmark (a convolution's forward and backward pass in both precisions),
cached per CPU, torch version and ISA limits, so it runs once per machine. CUDA takes bf16
where ``torch.cuda.is_bf16_supported()`` says so.

``ATEN_CPU_CAPABILITY`` and ``ONEDNN_MAX_CPU_ISA`` (which make torch and oneDNN behave as on
an older CPU) are honoured: with ``ATEN_CPU_CAPABILITY=avx2`` the CPU counts as AVX2-only.
"""

from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch

PRECISIONS = ('auto', 'fp32', 'bf16')
# oneDNN ISA limits (ONEDNN_MAX_CPU_ISA) that still allow its native bf16 kernels
_BF16_ISAS = ('AVX512_CORE_BF16', 'AVX512_CORE_FP16', 'AVX512_CORE_AMX', 'AVX512_CORE_AMX_FP16',
              'AVX10_1_512', 'AVX10_1_512_AMX', 'AVX10_1_512_AMX_FP16', 'AVX10_2_512',
              'AVX10_2_512_AMX_2', 'DEFAULT', 'ALL')


@dataclass(frozen=True)
class Precision:
    """The precision a run uses, what was asked for and why."""

    requested: str                  # auto, fp32 or bf16
    chosen: str                     # fp32 or bf16
    reason: str                     # one line for the log and the run's metadata
    native_bf16: bool               # the device has bf16 instructions that torch uses
    bf16_slowdown: float | None     # measured bf16 / fp32 step time here (None: not measured)

    @property
    def bf16(self) -> bool:
        """Whether to train under bfloat16 autocast."""
        return self.chosen == 'bf16'

    def as_dict(self) -> dict[str, Any]:
        """Plain metadata for a checkpoint or a run's JSON."""
        return asdict(self)

    def warning(self) -> str | None:
        """One line when an explicit bf16 runs emulated (slower than fp32), else None."""
        if self.requested != 'bf16' or self.native_bf16:
            return None
        if self.chosen == 'fp32':
            return (f'warning: --precision bf16 on a device without bfloat16 ({self.reason}): '
                    'training in fp32')
        slow = (f'a training step measured {self.bf16_slowdown:.1f}x the time of fp32 here'
                if self.bf16_slowdown is not None else 'it is emulated, usually several times '
                'slower than fp32')
        return (f'warning: --precision bf16 on a device without native bfloat16 ({self.reason}): '
                f'{slow}; --precision auto picks fp32 here')


def cpu_capability() -> str:
    """torch's CPU kernel level (AVX2, AVX512, ...), as limited by ATEN_CPU_CAPABILITY."""
    return str(torch.backends.cpu.get_cpu_capability())


def cpu_native_bf16() -> tuple[bool, str]:
    """Whether this CPU runs bfloat16 natively in torch, and the line that says why."""
    cap = cpu_capability()
    avx512_bf16 = bool(torch.cpu._is_avx512_bf16_supported())
    amx = bool(torch.cpu._is_amx_tile_supported())
    isa = os.environ.get('ONEDNN_MAX_CPU_ISA', '').strip().upper()
    if not (avx512_bf16 or amx):
        return False, f'CPU capability {cap}, no AVX512-BF16 or AMX'
    if not cap.startswith('AVX512'):
        return False, f'CPU has bf16 instructions but torch runs at capability {cap}'
    if isa and isa not in _BF16_ISAS:
        return False, f'ONEDNN_MAX_CPU_ISA={isa} excludes the bf16 kernels'
    return True, f'CPU capability {cap} with {"AMX" if amx else "AVX512-BF16"}'


def _cache_path() -> Path:
    base = os.environ.get('XDG_CACHE_HOME') or str(Path.home() / '.cache')
    return Path(base) / 'fsai-tools' / 'precision.json'


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo), else what platform knows."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return model


def cpu_line() -> str:
    """The CPU, torch's capability on it and the threads, for a benchmark's report."""
    return (f'CPU {cpu_model()}, {os.cpu_count()} cores, torch CPU capability '
            f'{cpu_capability()}, OMP_NUM_THREADS={os.environ.get("OMP_NUM_THREADS", "unset")}')


def _cache_key() -> str:
    env = ','.join(f'{k}={os.environ.get(k, "")}'
                   for k in ('ATEN_CPU_CAPABILITY', 'ONEDNN_MAX_CPU_ISA'))
    return f'{cpu_model()}|torch {torch.__version__}|{cpu_capability()}|{env}'


def measure_bf16_slowdown(reps: int = 3) -> float:
    """bf16-autocast step time over fp32 step time of a small convolution block on the CPU
    (forward and backward, channels-last as training runs it), the best of ``reps``."""
    with torch.random.fork_rng():           # the caller's random stream is left as it was
        torch.manual_seed(0)
        net = torch.nn.Sequential(torch.nn.Conv2d(16, 32, 3, padding=1), torch.nn.SiLU(),
                                  torch.nn.Conv2d(32, 32, 3, padding=1))
        x = torch.rand(4, 16, 48, 48)

    def step(bf16: bool) -> float:
        xi = x.contiguous(memory_format=torch.channels_last) if bf16 else x
        best = float('inf')
        for _ in range(reps + 1):           # the first is a warm-up
            t0 = time.perf_counter()
            with torch.autocast('cpu', dtype=torch.bfloat16, enabled=bf16):
                y = net(xi)
            y.float().sum().backward()
            best = min(best, time.perf_counter() - t0)
        return best

    fp32 = step(False)
    bf16 = step(True)
    return bf16 / fp32


def cached_bf16_slowdown() -> float:
    """:func:`measure_bf16_slowdown`, measured once per CPU, torch and ISA limits and cached
    in ``~/.cache/fsai-tools/precision.json`` (a cache that cannot be written is skipped)."""
    path, key = _cache_path(), _cache_key()
    try:
        cache = json.loads(path.read_text())
        if isinstance(cache, dict) and isinstance(cache.get(key), (int, float)):
            return float(cache[key])
    except (OSError, ValueError):
        cache = {}
    ratio = round(measure_bf16_slowdown(), 2)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f'.tmp{os.getpid()}')
        tmp.write_text(json.dumps({**(cache if isinstance(cache, dict) else {}), key: ratio}))
        tmp.replace(path)
    except OSError:
        pass
    return ratio


def choose_precision(requested: str, device: str = 'cpu') -> Precision:
    """Resolve ``auto`` / ``fp32`` / ``bf16`` for ``device`` (``cpu`` or ``cuda``)."""
    if requested not in PRECISIONS:
        raise ValueError(f'precision {requested!r}: one of {", ".join(PRECISIONS)}')
    if device.startswith('cuda'):
        native = bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
        why = 'CUDA device with bf16' if native else 'CUDA device without bf16'
        # autocast to bf16 fails outright on a GPU without it: fp32 there, with the warning
        chosen = 'bf16' if native and requested != 'fp32' else 'fp32'
        return Precision(requested, chosen, why, native, None)
    native, why = cpu_native_bf16()
    if requested == 'fp32':
        return Precision(requested, 'fp32', 'asked for', native, None)
    if not native:
        slow = cached_bf16_slowdown() if requested == 'bf16' else None
        chosen = 'bf16' if requested == 'bf16' else 'fp32'
        return Precision(requested, chosen, why, False, slow)
    slow = cached_bf16_slowdown()
    if requested == 'bf16':
        return Precision(requested, 'bf16', why, True, slow)
    if slow < 1.0:
        return Precision(requested, 'bf16', f'{why}; bf16 step {slow:.2f}x fp32 measured', True,
                         slow)
    return Precision(requested, 'fp32', f'{why}, but a bf16 step measured {slow:.2f}x fp32',
                     True, slow)
