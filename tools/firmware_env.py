"""One line before `make test`: do the firmware-in-the-loop tests run here, or what to install.

The simavr tests (tests/test_firmware_sim.py, tests/test_fw_flight.py) need gcc-avr,
avr-libc, simavr, libsimavr-dev and libelf-dev; without them they skip. This says so
before the run, with their number, instead of a line in pytest's summary at the end
(and says when even the host C compiler that builds the emulated boards is missing).
Exit status 0 either way (a machine without them still runs everything else).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from holofc.sim.world.fw_build import INSTALL_HINT, missing  # noqa: E402

SIMAVR_TESTS = ["tests/test_firmware_sim.py", "tests/test_fw_flight.py"]


def main() -> int:
    if missing("logic"):
        # the emulated boards are the firmware's C, built with the host compiler
        print(f"firmware: the emulated boards need {', '.join(missing('logic'))} to build the "
              "boards' logic: holofc emulate and its tests will fail without them")
    lacking = missing("sim")
    if not lacking:
        print("firmware: avr-gcc, simavr and libelf found: the firmware-in-the-loop tests run")
        return 0
    res = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-m",
                          "not slow", "-p", "no:cacheprovider", *SIMAVR_TESTS],
                         cwd=REPO, capture_output=True, text=True)
    n = sum("::" in line for line in res.stdout.splitlines())
    print(f"firmware: {n} firmware-in-the-loop tests will SKIP (missing: {', '.join(lacking)});"
          f" to run them: sudo {INSTALL_HINT} (what .ci/run does)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
