"""dslam: differentiable EKF-SLAM in JAX.

Layout: ``models`` (motion, measurement, noise), ``filter`` (state, EKF steps,
the jit-compiled scan), ``reference`` (float64 NumPy plain-loop EKF-SLAM),
``data`` (event stream, simulator, loaders), ``learn`` (training through the
filter), ``experiments`` (runs, sweeps, figures), ``metrics``, ``config``.
"""

__version__ = "0.1.0"
