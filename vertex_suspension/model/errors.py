"""The model layer's error type, below the parameter and kinematics modules that raise it."""


class ConfigError(ValueError):
    """A configuration value is missing, unknown, non-finite or physically impossible."""
