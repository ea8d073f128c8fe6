"""The project's nonlinear solvers, in one place.

Every solve in terrajax goes through this package: the elementwise
safeguarded Newton of the sinkage solve (`_elementwise`), the bracketed
scalar root (`_bracket`) and the small dense Newton (`_dense`) of the rover
operating point and slope limits, and the Levenberg-Marquardt least-squares
solver of the soil fits (`_lm`). Each reports a `RESULTS` status, takes its
tolerance from the one policy per dtype (`_tolerance`), and is
differentiated implicitly at its solution by its caller (`_implicit`),
never by unrolling iterations.
"""

from ._bracket import Bracket as Bracket
from ._bracket import ScalarRoot as ScalarRoot
from ._bracket import bracket_init as bracket_init
from ._bracket import bracket_point as bracket_point
from ._bracket import bracket_result as bracket_result
from ._bracket import bracket_update as bracket_update
from ._bracket import bracketed_root as bracketed_root
from ._dense import NewtonResult as NewtonResult
from ._dense import dense_newton as dense_newton
from ._elementwise import SecantState as SecantState
from ._elementwise import safeguarded_secant as safeguarded_secant
from ._elementwise import secant_start as secant_start
from ._elementwise import secant_step as secant_step
from ._implicit import implicit_root as implicit_root
from ._implicit import known_value as known_value
from ._implicit import zero_tangent as zero_tangent
from ._lm import LM_REASONS as LM_REASONS
from ._lm import LMSolution as LMSolution
from ._lm import levenberg_marquardt as levenberg_marquardt
from ._lm import lm_message as lm_message
from ._lm import residual_normal_equations as residual_normal_equations
from ._tolerance import default_tolerance as default_tolerance
from ._tolerance import balance_tolerance as balance_tolerance
from ._tolerance import quadrature_tolerance as quadrature_tolerance
from ._tolerance import worst_status as worst_status
