"""Build of the compiled modules, holofc._native and holofc._probe (the metadata is in
pyproject.toml).

holofc._native's sources are holofc/_native_src/*.c, one file per package it accelerates
(model_*, control_*, daemon_*, ...) and the binding layer (bind_*, module.c);
module.c includes them into one translation unit, so that the small helpers inline
across files as they did in the single file (the tick's instruction count) and the
statics stay private to the module.

The module is optional: where it cannot be compiled, pip still installs holofc and the
Python definitions it computes (numpy) run instead (slower; `holofc bench` says which
ran). -ffp-contract=off keeps the compiler from fusing multiply-adds, so that the C and
the Python float code it transcribes (the Smith predictor, the law's output side) round
alike (tests/test_native.py compares them).
"""

import platform
from pathlib import Path

from setuptools import Extension, setup

# 32-bit x86: SSE2 doubles, not the x87's 80-bit registers, so that C rounds as the
# Python float paths do (the Atom Z5xx has SSE2 and SSE3)
_X86_32 = platform.machine() in ("i386", "i486", "i586", "i686")
_FP = ["-msse2", "-mfpmath=sse"] if _X86_32 else []

setup(
    ext_modules=[
        Extension(
            "holofc._native",
            ["holofc/_native_src/module.c"],
            # module.c includes the files of holofc/_native_src and holofc/_codec.c (which
            # includes the boards' protocol.c), _world.c, _flightlog.c, _shell.c
            include_dirs=["holofc", "firmware/common"],
            depends=[*sorted(str(p) for p in Path("holofc/_native_src").glob("*.c")),
                     "holofc/_codec.c", "holofc/_world.c", "holofc/_flightlog.c",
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
