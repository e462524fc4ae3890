"""The process's allocator setting (robotrack_data.allocator), in a child process: it is process-wide."""

from __future__ import annotations

import os
import platform
import subprocess
import sys

import pytest

_PROBE = """
import resource, numpy as np
from robotrack_data.allocator import keep_freed_memory
set_ = keep_freed_memory()

def frame():  # a few full-image float64 arrays made and dropped, as the tracker does each frame
    arrays = [np.ones((540, 960)) for _ in range(4)]
    del arrays

for _ in range(3):
    frame()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    frame()
print(int(set_), resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _probe(env: dict[str, str]) -> tuple[bool, int]:
    out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, check=True)
    done, faults = out.stdout.split()
    return bool(int(done)), int(faults)


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc only")
def test_freed_arrays_are_reused_instead_of_faulted_in_again():
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    done, faults = _probe(env)
    assert done and faults < 1000  # without it, glibc trims the heap after each frame: 4,000 faults a frame here
    # the user's own glibc settings are left alone (and with them, the pages fault in again)
    done, faults = _probe({**env, "MALLOC_TRIM_THRESHOLD_": "131072"})
    assert not done and faults > 20 * 1000
