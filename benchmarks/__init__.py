"""Speed and accuracy benchmarks (not installed; run from the repository root).

``python -m benchmarks`` prints every table of ``docs/benchmarks.md``;
``python -m benchmarks.convergence`` the integrator's convergence study
(``docs/physics.md``). References: :mod:`benchmarks.numpy_plant` (plain numpy),
:mod:`benchmarks.scipy_plant` (``solve_ivp``), :mod:`benchmarks.legacy_plant` (the
previous kernel).
"""

import argparse


def cli_parser(module: str, doc: str) -> argparse.ArgumentParser:
    """The argument parser of ``python -m <module>``, described by ``doc``'s first paragraph."""
    return argparse.ArgumentParser(prog=f"python -m {module}", description=doc.split("\n\n")[0])
