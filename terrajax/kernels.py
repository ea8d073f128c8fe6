"""Validation-free kernels, for callers that are already under `jit`.

`terrajax.wheel_forces`, `terrajax.forces_at_sinkage` and `terrajax.sweep`
check concrete inputs on the host and then call these. Code that traces its
own function (fitting, limit solvers, benchmarks) calls these directly: they
never inspect values, out-of-domain states come back as NaN with
`status == RESULTS.invalid_input`, and they never raise.

`fast_exp` is the kernel's division-free exponential (`terrajax._fastmath`),
public with its `FAST_EXP_SCOPE` for the profile (`benchmarks/bench_profile.py`:
its cost per element, and its operations counted as one exp).
"""

from ._contact import contact_integrals as contact_integrals
from ._fastmath import FAST_EXP_SCOPE as FAST_EXP_SCOPE
from ._fastmath import fast_exp as fast_exp
from ._forces import unchecked_forces_at_sinkage as forces_at_sinkage
from ._rover import _unchecked_replace as unchecked_replace
from ._wheel_forces import unchecked_wheel_forces as wheel_forces
from ._sweep import _sweep_jit as sweep_grid

__all__ = [
    "wheel_forces",
    "forces_at_sinkage",
    "contact_integrals",
    "sweep_grid",
    "fast_exp",
    "FAST_EXP_SCOPE",
    "unchecked_replace",
]
