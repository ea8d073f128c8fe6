"""Public entry points of terrajax's solver layer, for other packages (fitting, tests).

The implementations live in the `terrajax._solvers` package; this module only re-exports
the names that are meant to be used outside terrajax.
"""

from ._solvers import LM_REASONS as LM_REASONS
from ._solvers import LMSolution as LMSolution
from ._solvers import NewtonResult as NewtonResult
from ._solvers import ScalarRoot as ScalarRoot
from ._solvers import balance_tolerance as balance_tolerance
from ._solvers import bracketed_root as bracketed_root
from ._solvers import default_tolerance as default_tolerance
from ._solvers import dense_newton as dense_newton
from ._solvers import implicit_root as implicit_root
from ._solvers import levenberg_marquardt as levenberg_marquardt
from ._solvers import quadrature_tolerance as quadrature_tolerance
from ._solvers import lm_message as lm_message
from ._solvers import residual_normal_equations as residual_normal_equations
from ._solvers import safeguarded_secant as safeguarded_secant
from ._solvers import worst_status as worst_status

__all__ = [
    "LM_REASONS",
    "LMSolution",
    "NewtonResult",
    "ScalarRoot",
    "balance_tolerance",
    "bracketed_root",
    "default_tolerance",
    "dense_newton",
    "implicit_root",
    "levenberg_marquardt",
    "lm_message",
    "quadrature_tolerance",
    "residual_normal_equations",
    "safeguarded_secant",
    "worst_status",
]
