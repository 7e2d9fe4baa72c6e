"""Corrupt copies of a C3D file read in child processes: a death by signal is a result, not a
crash of pytest.

:func:`mutants` writes seeded corrupt copies (one byte set to a random value, mostly in the
header and parameter section where the structure lives, or the file cut short);
:func:`read_in_children` reads them with :func:`phshape.io.read_take` in a few child
processes, each reading a batch and writing one status line per file before and after it, so
that a child killed by a signal names the file it died on and the next child resumes after it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

_CHILD = r"""
import json, sys, traceback
from phshape.errors import PhshapeError
from phshape.io import read_take
for path in sys.argv[1:]:
    print(json.dumps({"start": path}), flush=True)
    try:
        cap = read_take(path)
        status, what = "ok", f"{cap.n_frames} frames"
    except PhshapeError as exc:
        status, what = "error", str(exc)
    except BaseException as exc:
        status, what = "traceback", "".join(traceback.format_exception(exc))[-2000:]
    print(json.dumps({"path": path, "status": status, "what": what}), flush=True)
"""


def mutants(src: Path, out: Path, n: int, seed: int, *, cuts: int = 0) -> list[Path]:
    """``n`` copies of ``src`` with one byte changed and ``cuts`` copies cut short, in ``out``."""
    data = src.read_bytes()
    rng = np.random.default_rng(seed)
    structure = min(len(data), (data[0] + int(data[512 + 2])) * 512 + 512)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(n):
        buf = bytearray(data)
        at = int(rng.integers(0, structure if rng.random() < 0.85 else len(data)))
        buf[at] = int((buf[at] + rng.integers(1, 256)) % 256)     # never the same byte
        p = out / f"flip{i:04d}_{at}.c3d"
        p.write_bytes(bytes(buf))
        paths.append(p)
    for i in range(cuts):
        at = int(rng.integers(0, len(data)))
        p = out / f"cut{i:04d}_{at}.c3d"
        p.write_bytes(data[:at])
        paths.append(p)
    return paths


def read_in_children(paths: list[Path], *, batch: int = 50, timeout_s: float = 240.0) -> dict:
    """Read every file in child processes; ``{path: (status, what)}``.

    ``status`` is ``ok``, ``error`` (a :class:`PhshapeError`: the clear message), ``traceback``
    (any other exception) or ``signal N`` / ``exit N`` / ``timeout`` (the child died on it).
    """
    env = dict(os.environ)          # PYTHONPATH names the phshape under test
    results: dict[str, tuple[str, str]] = {}
    todo = [str(p) for p in paths]
    restarts = 0
    while todo and restarts <= len(paths):
        chunk, todo = todo[:batch], todo[batch:]
        try:
            proc = subprocess.run([sys.executable, "-c", _CHILD, *chunk], capture_output=True,
                                  text=True, timeout=timeout_s, env=env)
            out, code = proc.stdout, proc.returncode
        except subprocess.TimeoutExpired as exc:
            out = exc.stdout.decode() if isinstance(exc.stdout, bytes) else (exc.stdout or "")
            code = None
        started = None
        for line in out.splitlines():
            rec = json.loads(line)
            if "start" in rec:
                started = rec["start"]
            else:
                results[rec["path"]] = (rec["status"], rec["what"])
                started = None
        if started is not None:          # the child died while reading this file
            results[started] = (("timeout" if code is None else
                                 f"signal {-code}" if code < 0 else f"exit {code}"), "")
            todo = chunk[chunk.index(started) + 1:] + todo
            restarts += 1
        elif code != 0:
            rest = [p for p in chunk if p not in results]
            for p in rest:
                results[p] = (f"exit {code}", "")
    return results
