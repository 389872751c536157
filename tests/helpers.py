"""Helpers shared by tests that run the ``fleet`` CLI."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

BIN = Path(sys.executable).parent


def fleet(args, env, processes, timeout=600):
    """Run ``fleet ARGS`` as a reaped child; returns (exit code, combined output)."""
    process = processes.start([str(BIN / 'fleet'), *map(str, args)], env)
    try:
        out, _ = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        out, _ = process.communicate()
        raise AssertionError(f'fleet {args} timed out; output:\n{out}')
    return process.returncode, out


def metrics(out_dir: Path) -> dict:
    return json.loads((Path(out_dir) / 'metrics.json').read_text())
