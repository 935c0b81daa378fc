"""Speed and accuracy benchmarks (not installed; run from the repository root).

``python -m benchmarks`` prints every table of ``docs/benchmarks.md``;
``python -m benchmarks.convergence`` the integrator's convergence study
(``docs/physics.md``). References: :mod:`benchmarks.numpy_plant` (plain numpy),
:mod:`benchmarks.scipy_plant` (``solve_ivp``), :mod:`benchmarks.legacy_plant` (the
previous kernel).
"""
