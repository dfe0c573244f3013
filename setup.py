"""The compiled part of the shield; everything else is in pyproject.toml.  The C shield core
(shields/core/corridor_shield.c, plain C99) and its CPython binding (shields/_core.c) are required: a build
without a C compiler stops with one line saying so."""

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

REQUIREMENT = "a C99 compiler (gcc or clang) and the Python headers are required"


class BuildCore(build_ext):
    """build_ext that turns any compiler failure into one clear line."""

    def run(self):
        try:
            super().run()
        except Exception as exc:  # setuptools raises several distutils error types here
            raise SystemExit(
                f"corridor-safe: building the C shield core failed ({exc}); {REQUIREMENT}"
            ) from None

    def build_extension(self, ext):
        try:
            super().build_extension(ext)
        except Exception as exc:
            raise SystemExit(
                f"corridor-safe: building the C shield core failed ({exc}); {REQUIREMENT}"
            ) from None


setup(
    cmdclass={"build_ext": BuildCore},
    ext_modules=[
        Extension(
            "corridor_safe.shields._core",
            ["shields/_core.c", "shields/core/corridor_shield.c"],
            depends=["shields/core/corridor_shield.h"],
            extra_compile_args=["-O2", "-std=c99"],
            libraries=["m"],
        )
    ],
)
