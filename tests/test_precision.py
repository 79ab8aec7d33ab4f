"""--precision auto: bf16 only where the device runs it natively (measured, cached, recorded)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from fsai_tools.pipelines.precision import cached_bf16_slowdown, choose_precision, cpu_native_bf16

AVX2 = {'ATEN_CPU_CAPABILITY': 'avx2', 'ONEDNN_MAX_CPU_ISA': 'AVX2'}


def _choose_in_subprocess(requested: str, env: dict[str, str], cache: Path) -> dict:
    code = ('import json, sys; from fsai_tools.pipelines.precision import choose_precision; '
            'p = choose_precision(sys.argv[1]); '
            'print(json.dumps({**p.as_dict(), "warning": p.warning()}))')
    res = subprocess.run([sys.executable, '-c', code, requested], capture_output=True, text=True,
                         env={**os.environ, **env, 'XDG_CACHE_HOME': str(cache)}, timeout=120)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


def test_auto_is_fp32_on_an_avx2_only_cpu_and_bf16_warns_with_a_measured_factor(
        tmp_path: Path) -> None:
    auto = _choose_in_subprocess('auto', AVX2, tmp_path)
    assert auto['chosen'] == 'fp32' and not auto['native_bf16'] and 'AVX2' in auto['reason']
    assert auto['warning'] is None and auto['bf16_slowdown'] is None   # nothing was timed
    bf16 = _choose_in_subprocess('bf16', AVX2, tmp_path)
    assert bf16['chosen'] == 'bf16' and bf16['bf16_slowdown'] > 0
    assert bf16['warning'].startswith('warning: --precision bf16') and 'x the time of fp32' in \
        bf16['warning'] and '\n' not in bf16['warning']
    cache = json.loads((tmp_path / 'fsai-tools' / 'precision.json').read_text())
    assert [k for k in cache if 'ATEN_CPU_CAPABILITY=avx2' in k]


def test_the_measurement_is_cached_per_cpu_and_isa_limit(tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv('XDG_CACHE_HOME', str(tmp_path))
    first = cached_bf16_slowdown()
    path = tmp_path / 'fsai-tools' / 'precision.json'
    cache = json.loads(path.read_text())
    assert list(cache.values()) == [first]
    key = next(iter(cache))
    path.write_text(json.dumps({key: 42.0}))          # a cached value is read, not re-measured
    assert cached_bf16_slowdown() == 42.0
    other = 'SSE41' if os.environ.get('ONEDNN_MAX_CPU_ISA') != 'SSE41' else 'AVX2'
    monkeypatch.setenv('ONEDNN_MAX_CPU_ISA', other)   # another ISA limit is another entry
    cached_bf16_slowdown()
    assert len(json.loads(path.read_text())) == 2


def test_explicit_choices_and_refusal() -> None:
    fp32 = choose_precision('fp32')
    assert fp32.chosen == 'fp32' and fp32.warning() is None
    native, why = cpu_native_bf16()
    assert why and choose_precision('auto').native_bf16 == native
    with pytest.raises(ValueError, match='fp8'):
        choose_precision('fp8')
