"""Build of the one compiled module, holofc._native (the metadata is in pyproject.toml).

The module is optional: where it cannot be compiled, pip still installs holofc and the
Python definitions it computes (numpy) run instead (slower; `holofc bench` says which
ran). -ffp-contract=off keeps the compiler from fusing multiply-adds, so that the C and
the Python float code it transcribes (the Smith predictor, the law's output side) round
alike (tests/test_native.py compares them).
"""

import platform

from setuptools import Extension, setup

# 32-bit x86: SSE2 doubles, not the x87's 80-bit registers, so that C rounds as the
# Python float paths do (the Atom Z5xx has SSE2 and SSE3)
_X86_32 = platform.machine() in ("i386", "i486", "i586", "i686")
_FP = ["-msse2", "-mfpmath=sse"] if _X86_32 else []

setup(
    ext_modules=[
        Extension(
            "holofc._native",
            ["holofc/_native.c"],
            # _native.c includes holofc/_codec.c, which includes the boards' protocol.c
            include_dirs=["firmware/common"],
            depends=["holofc/_codec.c", "holofc/_world.c", "holofc/_flightlog.c",
                     "holofc/_shell.c", "firmware/common/protocol.c",
                     "firmware/common/protocol.h"],
            extra_compile_args=["-O2", "-ffp-contract=off", *_FP, "-std=c11", "-Wall", "-Wextra",
                                "-Wno-unused-parameter", "-Wno-missing-field-initializers",
                                "-Wno-cast-function-type"],
            optional=True,
        ),
        # callgrind client requests and an allocation counter around one call: what
        # `holofc bench` counts the flight core's tick with (holofc.tickcount)
        Extension(
            "holofc._probe",
            ["holofc/_probe.c"],
            extra_compile_args=["-O2", "-std=c11", "-Wall", "-Wextra",
                                "-Wno-unused-parameter", "-Wno-missing-field-initializers",
                                "-Wno-cast-function-type"],
            optional=True,
        ),
    ]
)
