"""Domain errors of the pure library. Each subclasses ValueError; only the
server's routes turn them into HTTP errors."""


class TgldError(ValueError):
    """Base class of every domain error raised by ``tgld``."""


class ScenarioError(TgldError):
    """A scenario file or record is invalid. The message names the field and the reason."""


class ParameterError(TgldError):
    """A parameter record holds an invalid value."""


class ModelWeightsError(TgldError):
    """Shipped model weights are missing or do not match what the code expects."""
