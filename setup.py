"""Only the compiled part of the shield lives here; everything else is in pyproject.toml.  ``optional``:
without a C compiler the package still installs, and the shield runs its numpy code alone
(``corridor_safe.shields.COMPILED`` says which)."""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "corridor_safe.shields._fast",
            ["shields/_fast.c"],
            optional=True,
            extra_compile_args=["-O2", "-std=c99"],
        )
    ]
)
