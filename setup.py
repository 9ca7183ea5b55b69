"""The one compiled part: the single Dubins query in C (gcs/planning/_dubins_c.c).

Optional: where no C compiler is at hand the install goes on without it and
gcs.planning.dubins uses its Python code, which gives the same numbers (tests/test_dubins.py);
`python bench/bench_core.py` says which one it timed. Everything else is in pyproject.toml.
"""

import sys

from setuptools import Extension, setup

# no fused multiply-adds: the C code then rounds exactly as the Python code it mirrors
FLAGS = [] if sys.platform == "win32" else ["-ffp-contract=off", "-fno-fast-math"]

setup(
    ext_modules=[
        Extension(
            "gcs.planning._dubins_c",
            sources=["gcs/planning/_dubins_c.c"],
            extra_compile_args=FLAGS,
            optional=True,
        )
    ]
)
