"""Exceptions of rfgun_ros. Import them from here; none of them needs rclpy."""


class ConfigError(ValueError):
    """A bad parameter, scenario or config value.

    The message names the key, the offending value and the expected unit or range,
    e.g. ``"plant.V_k_max = -1.0: expected a positive flow in m^3/s"``.
    """


class BagError(OSError):
    """An MCAP bag cannot be written or read (path, permissions, format, missing schema)."""


class ModelError(RuntimeError):
    """The plant or controller model is inconsistent or its simulation failed."""


class SolverError(RuntimeError):
    """An optimisation (MPC/QP) or identification solver failed or returned no usable result."""
