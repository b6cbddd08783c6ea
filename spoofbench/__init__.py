"""spoofbench: a benchmark for detectors of gradual GNSS spoofing on road vehicles."""

from spoofbench.episode import OBS_COLUMNS, OPTIONAL_OBS_COLUMNS, TRUTH_COLUMNS, Episode
from spoofbench.errors import ConfigError, DataError, DetectorError, SpoofbenchError

__version__ = "0.1.0"

__all__ = [
    "OBS_COLUMNS", "OPTIONAL_OBS_COLUMNS", "TRUTH_COLUMNS", "Episode",
    "ConfigError", "DataError", "DetectorError", "SpoofbenchError", "__version__",
]
