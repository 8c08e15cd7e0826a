"""Build of the one compiled module, holofc._native (the metadata is in pyproject.toml).

The module is optional: where it cannot be compiled, pip still installs holofc and the
Python float paths it transcribes run instead (slower; `holofc bench` says which ran).
-ffp-contract=off keeps the compiler from fusing multiply-adds, so that the C and the
Python float paths round alike (tests/test_native.py compares them).
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "holofc._native",
            ["holofc/_native.c"],
            extra_compile_args=["-O2", "-ffp-contract=off", "-std=c11", "-Wall", "-Wextra",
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
