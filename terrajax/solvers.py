"""Public entry points of terrajax's solver layer, for other packages (fitting).

The implementations live in `terrajax._solvers`; this module only re-exports
the names that are meant to be used outside terrajax.
"""

from ._solvers import LM_REASONS as LM_REASONS
from ._solvers import LMSolution as LMSolution
from ._solvers import default_tolerance as default_tolerance
from ._solvers import levenberg_marquardt as levenberg_marquardt
from ._solvers import lm_message as lm_message
from ._solvers import residual_normal_equations as residual_normal_equations

__all__ = ["LM_REASONS", "LMSolution", "default_tolerance", "levenberg_marquardt",
           "lm_message", "residual_normal_equations"]
