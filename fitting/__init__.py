"""Soil parameter identification from single-wheel test logs."""

from ._fit import DEFAULT_FREE as DEFAULT_FREE
from ._fit import default_free as default_free
from ._fit import default_starts as default_starts
from ._fit import AngleStats as AngleStats
from ._fit import FitOptions as FitOptions
from ._fit import FitResult as FitResult
from ._fit import IdentifiabilityWarning as IdentifiabilityWarning
from ._fit import fit_soil as fit_soil
from ._fit import fit_soil_batch as fit_soil_batch
from ._log import DomainWarning as DomainWarning
from ._result import angle_groups as angle_groups
from ._log import LogError as LogError
from ._log import LogMeta as LogMeta
from ._log import ResidualScales as ResidualScales
from ._log import WheelLog as WheelLog
from ._log import WheelLogBatch as WheelLogBatch
from ._log import builtin_log as builtin_log
from ._log import builtin_log_names as builtin_log_names
from ._log import concat_logs as concat_logs
from ._log import load_log as load_log
from ._log import pad_log as pad_log
from ._log import pad_logs as pad_logs
from ._log import residual_scales as residual_scales
from ._log import save_log as save_log
from ._log import select as select
from ._synth import synthesize as synthesize
