"""The config's one error type. Imports nothing of ours."""


class ConfigError(ValueError):
    """A config file or override is invalid (unknown key, wrong type, missing file); the message names it."""


__all__ = ["ConfigError"]
