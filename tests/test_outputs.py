"""The atomic-output helper: refusals before any work, locks, sweeps, renames, cleanup."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from fsai_tools.outputs import OutputError, atomic_output, leftovers, write_atomic


def _hidden(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith('.'))


def test_folder_built_then_renamed_and_force_replaces(tmp_path: Path) -> None:
    out = tmp_path / 'a' / 'b'
    with atomic_output(out) as tmp:
        assert tmp.parent == out.parent and not out.exists()
        (tmp / 'x').write_text('1')
    assert (out / 'x').read_text() == '1' and not leftovers(out)
    with pytest.raises(OutputError, match='exists already; pass --force'), atomic_output(out):
        pytest.fail('the body must not run')
    with atomic_output(out, force=True) as tmp:
        (tmp / 'y').write_text('2')
    assert sorted(p.name for p in out.iterdir()) == ['y'] and _hidden(out.parent) == []


def test_output_never_is_contains_or_lies_inside_an_input(tmp_path: Path) -> None:
    data = tmp_path / 'data'
    data.mkdir()
    (data / 'f.parquet').write_bytes(b'x')
    for out, how in ((data, 'is the input'), (data / 'sub', 'lies inside the input'),
                     (tmp_path, 'contains the input'),
                     (data / 'f.parquet', 'lies inside the input')):
        kind = 'file' if out.suffix else 'dir'
        with pytest.raises(OutputError, match=how), atomic_output(out, force=True, inputs=[data],
                                                                  kind=kind):
            pytest.fail('the body must not run')
    link = tmp_path / 'link'
    link.symlink_to(data)
    with pytest.raises(OutputError, match='is the input'), atomic_output(link, force=True,
                                                                         inputs=[data]):
        pytest.fail('the body must not run')
    assert (data / 'f.parquet').read_bytes() == b'x'


def test_file_output_replaced_without_leftovers_and_keeps_its_suffix(tmp_path: Path) -> None:
    f = tmp_path / 'curve.json'
    with atomic_output(f, kind='file') as tmp:
        assert tmp.suffix == '.json'
        tmp.write_text('a')
    with pytest.raises(OutputError, match='exists already'), atomic_output(f, kind='file'):
        pass
    with atomic_output(f, kind='file', force=True) as tmp:
        tmp.write_text('b')
    assert f.read_text() == 'b' and _hidden(tmp_path) == []
    with pytest.raises(OutputError, match='is a folder'), atomic_output(tmp_path, kind='file',
                                                                        force=True):
        pass
    with pytest.raises(OutputError, match='is a file, not a folder'), atomic_output(f, force=True):
        pass


def test_failure_removes_the_temporary_and_the_parents_it_made(tmp_path: Path) -> None:
    with pytest.raises(ZeroDivisionError), atomic_output(tmp_path / 'n' / 'm' / 'k') as tmp:
        (tmp / 'q').write_text('1')
        _ = 1 / 0
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(KeyboardInterrupt), atomic_output(tmp_path / 'k') as tmp:
        raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def test_dead_runs_are_swept_and_write_atomic_still_works(tmp_path: Path) -> None:
    (tmp_path / '.z.tmp-1-dead').mkdir()
    (tmp_path / '.z.tmp').mkdir()
    (tmp_path / '.z.old-2').mkdir()
    (tmp_path / '.z.lock').write_text('')
    write_atomic(tmp_path / 'z', False, lambda tmp: (tmp / 'f').write_text('1'))
    assert _hidden(tmp_path) == [] and (tmp_path / 'z' / 'f').exists()


def test_a_second_writer_fails_fast_and_a_killed_one_leaves_no_lock(tmp_path: Path) -> None:
    busy = tmp_path / 'v'
    with (atomic_output(busy), pytest.raises(OutputError, match='another fsai run is writing'),
          atomic_output(busy)):
        pass
    out = tmp_path / 'w'
    code = ('import sys, time; from fsai_tools.outputs import atomic_output\n'
            f'with atomic_output({str(out)!r}) as t:\n'
            '    print(t, flush=True); time.sleep(60)\n')
    proc = subprocess.Popen([sys.executable, '-c', code], stdout=subprocess.PIPE, text=True)
    try:
        tmp = Path(proc.stdout.readline().strip())
        assert tmp.is_dir()
        t0 = time.perf_counter()
        with pytest.raises(OutputError, match='another fsai run'), atomic_output(out):
            pass
        assert time.perf_counter() - t0 < 1
    finally:
        proc.kill()
        proc.wait()
    assert tmp.exists()  # SIGKILL: nothing could clean up, but the kernel dropped the lock
    with atomic_output(out) as t:
        (t / 'ok').write_text('1')
    assert _hidden(tmp_path) == [] and (out / 'ok').exists()
