"""The kernels' cache is named by a digest of the fleet's sources (fleet_common.jit)."""
import sys
from pathlib import Path

import fleet_common.jit
from fleet_bringup.warmup import remove_stale_caches
from fleet_common.jit import KERNEL_PACKAGES, kernel_cache_dir, source_digest


def test_the_digest_changes_with_the_modules_that_hold_kernels_only(tmp_path, monkeypatch):
    package = tmp_path / 'digest_probe'
    (package / 'sub').mkdir(parents=True)
    (package / '__init__.py').write_text('')
    (package / 'sub' / 'law.py').write_text('GAIN = 1.0\n@kernel\ndef law(x):\n    return GAIN * x\n')
    (package / 'node.py').write_text('import rclpy\n')
    monkeypatch.syspath_prepend(str(tmp_path))
    first = source_digest(('digest_probe',))
    assert source_digest(('digest_probe',)) == first
    (package / 'node.py').write_text('import rclpy  # no kernel here\n')
    assert source_digest(('digest_probe',)) == first
    (package / 'sub' / 'law.py').write_text('GAIN = 2.0\n@kernel\ndef law(x):\n    return GAIN * x\n')
    second = source_digest(('digest_probe',))  # a constant the kernel compiles in
    (package / 'sub' / 'more.py').write_text('import numba\n')
    third = source_digest(('digest_probe',))
    (package / 'sub' / 'more.py').rename(package / 'moved.py')
    assert len({first, second, third, source_digest(('digest_probe',))}) == 4


def test_the_cache_lives_in_this_environment_under_the_digest_of_the_fleet_packages():
    cache = kernel_cache_dir()
    assert cache == Path(sys.prefix) / 'var' / 'cache' / 'fleet-kernels' / source_digest(KERNEL_PACKAGES)


def test_the_warmup_removes_the_caches_of_earlier_sources(tmp_path, monkeypatch):
    current, stale = tmp_path / 'aaaa', tmp_path / 'bbbb'
    for directory in (current, stale):
        (directory / 'law').mkdir(parents=True)
    monkeypatch.setattr(fleet_common.jit, 'kernel_cache_dir', lambda: current)
    remove_stale_caches()
    assert [p.name for p in tmp_path.iterdir()] == ['aaaa']
