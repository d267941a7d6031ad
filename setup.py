"""The one C extension of the package; everything else is declared in pyproject.toml.

``mmteleop.channel._wire`` is the transport's byte layer in C (see its source). It is
optional: without a C compiler the package still installs, and the Python functions of
``mmteleop.channel.codec`` serve in its place.
"""

import numpy
from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "mmteleop.channel._wire",
            ["src/mmteleop/channel/_wire.c"],
            include_dirs=[numpy.get_include()],
            extra_compile_args=["-O2"],
            optional=True,
        )
    ]
)
