"""terrajax: differentiable terramechanics for planetary-rover slope traversability.

The single-wheel model of Ishigami et al. (2006) as JAX kernels: stresses and
forces at a sinkage, the load-to-sinkage solve (implicitly differentiated),
batched grid sweeps, rover statics and slope limits.
"""

from importlib import metadata as _metadata

from . import io as io
from . import kernels as kernels
from . import paper as paper
from . import soils as soils
from . import solvers as solvers
from ._contact import DEFAULT_NODES as DEFAULT_NODES
from ._contact import REFERENCE_NODES as REFERENCE_NODES
from ._forces import WheelForces as WheelForces
from ._jit import jit as jit
from ._jit import compile_mode as compile_mode
from ._jit import set_compile_mode as set_compile_mode
from ._threads import set_batch_threads as set_batch_threads
from ._threads import batch_threads as batch_threads
from ._threads import in_threads as in_threads
from ._program_cache import program_cache_dir as program_cache_dir
from ._program_cache import program_cache_max_bytes as program_cache_max_bytes
from ._program_cache import preload_programs as preload_programs
from ._program_cache import program_cache_stamp as program_cache_stamp
from ._program_cache import set_program_cache as set_program_cache
from ._program_cache import used_programs as used_programs
from ._angles import contact_angles as contact_angles
from ._forces import forces_at_sinkage as forces_at_sinkage
from ._params import Soil as Soil
from ._params import Wheel as Wheel
from ._results import RESULTS as RESULTS
from ._blocks import CHUNK_STATES as CHUNK_STATES
from ._sinkage import residual_tolerance as residual_tolerance
from ._sinkage import solve_sinkage as solve_sinkage
from ._wheel_forces import wheel_forces as wheel_forces
from ._sweep import Sweep as Sweep
from ._sweep import sweep as sweep
from ._distributed import distributed_initialize as distributed_initialize
from ._distributed import process_slice as process_slice
from ._distributed import shard_leading_axis as shard_leading_axis
from ._io import load_soil as load_soil
from ._io import save_soil as save_soil

try:  # the one version number is in pyproject.toml
    __version__ = _metadata.version("terrajax")
except _metadata.PackageNotFoundError:  # a source tree on sys.path, not installed
    __version__ = "0+unknown"

from . import rovers as rovers
from ._gravity import EARTH as EARTH
from ._gravity import MARS as MARS
from ._gravity import MOON as MOON
from ._gravity import gravity_from_name as gravity_from_name
from ._operating_point import OperatingPoint as OperatingPoint
from ._rover import Rover as Rover
from ._operating_point import operating_point as operating_point
from ._rover import tipover_slope as tipover_slope
from ._rover import wheel_loads as wheel_loads
from ._limits import LIMITS as LIMITS
from ._limits import Limit as Limit
from ._limits import classify_limit as classify_limit
from ._bearing import BearingCapacity as BearingCapacity
from ._bearing import lateral_bearing_capacity as lateral_bearing_capacity
from ._bearing import soil_failure_ratio as soil_failure_ratio
from ._limits import MaxSlope as MaxSlope
from ._traversability import TraversabilityMap as TraversabilityMap
from ._limits import max_slope as max_slope
from ._design import optimise_design as optimise_design
from ._design import required_torque as required_torque
from ._design import traction_efficiency as traction_efficiency
from ._traversability import traversability_map as traversability_map
