"""Builds the compiled QP core (controllers/_core/wbc_qp.cpp -> controllers._wbc_qp); everything else is in
pyproject.toml. Header-only dependencies, found in the build environment: Eigen (cmeel-eigen), proxsuite's C++
headers (shipped in its wheel) and pybind11. Needs a C++17 compiler; without one the install goes on without the
core (``optional``: setuptools reports the failure) and the controller runs its Python core (controllers/qp.py)."""

from importlib.metadata import distribution

from pybind11.setup_helpers import Pybind11Extension
from setuptools import setup


def _include(dist: str, sub: str = "") -> str:
    path = distribution(dist).locate_file(f"cmeel.prefix/include{sub}")
    if not path.exists():
        raise RuntimeError(f"{dist}: its headers are not at {path}; is the build environment's {dist} a cmeel wheel?")
    return str(path)


core = Pybind11Extension(
    "controllers._wbc_qp",
    ["controllers/_core/wbc_qp.cpp"],
    cxx_std=17,
    optional=True,
    # Third-party headers as system headers (their warnings are theirs). The baseline instruction set and no OpenMP:
    # the same QP gives the same bits on every run (see the source).
    extra_compile_args=["-isystem", _include("cmeel-eigen", "/eigen3"), "-isystem", _include("proxsuite"), "-O3",
                        "-DNDEBUG", "-fno-fast-math"],
)

setup(ext_modules=[core])
