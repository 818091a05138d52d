# The public names of ``pileimg``: read by type checkers and, at run time, by
# lazy_loader.attach_stub in __init__.py, which imports each on first use.
from .errors import ConfigError, FitError, InputError, PileimgError
from .profiles import COLUMNS, SIDES, ProfileTable, make_profile_table
from .models import DryTail, OverhangError, WetTail
from .fit import FitResult, fit_profiles, fit_tail
from .scene import Scene, load_scene
from .average import deviation_profile
from .align import Alignment, align_profiles
from .average import deviation_from_fit
from .calibration import Calibration, calibrate
from .extraction import ExtractOptions, FrameResult, extract_profiles, profile_table
from .analysis import Analysis, analyze

__version__: str

__all__ = [
    "__version__",
    "PileimgError",
    "InputError",
    "FitError",
    "ConfigError",
    "COLUMNS",
    "SIDES",
    "ProfileTable",
    "make_profile_table",
    "DryTail",
    "WetTail",
    "OverhangError",
    "FitResult",
    "fit_tail",
    "fit_profiles",
    "Scene",
    "load_scene",
    "deviation_profile",
    "Alignment",
    "align_profiles",
    "deviation_from_fit",
    "Calibration",
    "calibrate",
    "ExtractOptions",
    "FrameResult",
    "extract_profiles",
    "profile_table",
    "Analysis",
    "analyze",
]
