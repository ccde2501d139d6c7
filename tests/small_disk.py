"""A small filesystem of the test's own, and a way to fill it: the full disk of issue 23 made for real.

A tmpfs of a few MB is mounted on a folder under the test's tmp_path (root only: `make test` runs as root
here and in CI, as its apt-get setup needs); ``fill`` writes a file until the kernel answers ENOSPC, and
removing that file is the experimenter freeing space.
"""

from __future__ import annotations

import errno
import os
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest


@contextmanager
def small_disk(folder: Path, size_mb: int) -> Iterator[Path]:
    """``folder`` as a ``size_mb`` MB tmpfs for the block; unmounted after."""
    folder.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        pytest.fail("this test mounts a small tmpfs to fill a disk for real: run it as root (make test does "
                    "here and in CI)")
    subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_mb}m", "tmpfs", str(folder)], check=True)
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], check=False)


def fill(folder: Path) -> Path:
    """Write ``folder/filler`` until the disk is full (ENOSPC); its path, to free the space again."""
    path = folder / "filler"
    chunk = b"\0" * 65536
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    try:
        while True:
            try:
                if os.write(fd, chunk) < len(chunk):
                    chunk = chunk[: len(chunk) // 2] or b"\0"
            except OSError as exc:
                if exc.errno != errno.ENOSPC:
                    raise
                if len(chunk) == 1:
                    return path
                chunk = chunk[: len(chunk) // 2]
    finally:
        os.close(fd)
