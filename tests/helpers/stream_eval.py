"""Runs `jaxnav evaluate ARGS`; used by tests as a subprocess that can be killed.

With JAXNAV_TEST_STALL_AT=N the run stalls once its N-th chunk file is on disk, so that a
test can SIGKILL it part-way however fast this machine computes the chunks.
"""

import os
import sys
import time

from jaxnav.cli import _main as cli
from jaxnav.runs import _resume

STALL_AT = int(os.environ.get("JAXNAV_TEST_STALL_AT", "0"))
save = _resume.RunDir.save


def stalling_save(self, i, lo, hi, arrays):
    save(self, i, lo, hi, arrays)
    if STALL_AT and i + 1 >= STALL_AT:
        time.sleep(3600)


_resume.RunDir.save = stalling_save
sys.exit(cli.main(sys.argv[1:]))
