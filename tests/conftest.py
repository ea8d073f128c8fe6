"""Test configuration: float64 everywhere, and a persistent compilation cache.

The library never sets either itself. The suite is dominated by XLA
compilation (every test compiles its own solvers), so it keeps JAX's
persistent compilation cache in the checkout (`.jax_cache/`, ignored by git):
a second run of the suite loads what the first compiled. No test asserts a
timing. Command-line tests that start `terrajax` processes point them at the
same folder (`TERRAJAX_CACHE_DIR`, see `cache_env`).

The suite compiles for compile time, not run time (`TEST_XLA_FLAGS`, added
to `XLA_FLAGS` of this process and of the processes it starts): XLA's
classic loop emitters and LLVM at -O0. Measured from a cold cache on the
2-core CPU: the whole suite in 3:04 against 4:57-5:30 with XLA's defaults, for
the same 226 passes; one `operating_point` program compiles in 3.3 s
instead of 9.5 s and runs 4.6x slower (158 against 34 ms), which the tests'
small batches never feel. The arithmetic is the same IEEE operations on
either path (results agree to ~1e-16 relative), but only with LLVM's module
in one piece (`--xla_cpu_parallel_codegen_split_count=1`): split for
parallel code generation, the classic emitters at -O0 computed some contact
programs wrongly, depending on the batch size (session 23: one state's F_x
1e-7 of the load off at the reference grade in a batch of 256, right in
batches of 1-16; session 22's kernel the same at 16; XLA's defaults, or -O1,
right at every size). One piece compiled no slower on this CPU. The library and the
command line never set these flags: `terrajax report` in `.ci/run` runs
XLA's defaults end to end, and `TERRAJAX_TEST_XLA_DEFAULTS=1` runs the suite
with them too.

The suite runs on every core (pytest-xdist, `-n auto` in pyproject's addopts;
`-n 0` runs it in one process): compilation is single-threaded, so two workers
on two cores compile two functions at once. Whole modules go to one worker
(`--dist loadfile`), so that a module fixture's compilations are shared by
its tests and made once; the workers share the persistent cache, so a
function another worker has compiled is loaded, not compiled again.
"""

import os
from pathlib import Path

import jax
import pytest

#: The checkout's `.jax_cache/`, or ``$TERRAJAX_CACHE_DIR`` where set (as `.ci/run` does,
#: for the same folder; a measurement of a cold suite beside a running one sets its own).
CACHE_DIR = Path(
    os.environ.get("TERRAJAX_CACHE_DIR") or Path(__file__).resolve().parent.parent / ".jax_cache"
).resolve()

#: XLA flags of the test processes and those they start (module docstring).
TEST_XLA_FLAGS = (
    "--xla_cpu_use_fusion_emitters=false",
    "--xla_backend_optimization_level=0",
    "--xla_cpu_parallel_codegen_split_count=1",
)


def with_test_xla_flags(flags: str = "") -> str:
    """`flags` (an XLA_FLAGS value) with each of `TEST_XLA_FLAGS` it does not set, unless
    turned off; a flag already there, whatever its value, is left as it is."""
    if os.environ.get("TERRAJAX_TEST_XLA_DEFAULTS") == "1":
        return flags
    have = flags.split()
    names = {f.split("=")[0] for f in have}
    return " ".join(have + [f for f in TEST_XLA_FLAGS if f.split("=")[0] not in names])


# Before JAX starts its backend (it reads XLA_FLAGS once, then); xdist workers
# inherit the controller's environment, hence no flag twice.
_flags = with_test_xla_flags(os.environ.get("XLA_FLAGS", ""))
if _flags:
    os.environ["XLA_FLAGS"] = _flags
jax.config.update("jax_enable_x64", True)
jax.config.update("jax_compilation_cache_dir", str(CACHE_DIR))
# As the command line (terrajax_app/_cli_cache.py): JAX's 1 s default would skip
# many of the project's 0.5-1 s compilations.
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


@pytest.fixture
def cache_env():
    """Environment for a `terrajax` subprocess that shares the suite's cache."""
    env = dict(os.environ, TERRAJAX_CACHE_DIR=str(CACHE_DIR))
    env.pop("TERRAJAX_NO_CACHE", None)
    return env


#: Test modules by decreasing cold-cache cost (their compilations, measured with
#: scripts/compile_counter.py); the others follow in collection order. pytest-xdist
#: hands out whole modules in this order (`--no-loadscope-reorder`), longest first,
#: so that two workers finish at about the same time.
HEAVY_FIRST = (
    "test_limits.py",
    "test_gradients.py",
    "test_fit_real.py",
    "test_fit_chunks.py",
    "test_fit.py",
    "test_contact.py",
    "test_fuzz.py",
    "test_cli.py",
    "test_rover.py",
    "test_sharding.py",
    "test_bearing.py",
)


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: order within


@pytest.fixture
def throughput_tier():
    """The throughput tier for the whole test, whatever the process's call count.

    For tests that count a latency-bound entry point's compilations: its first
    16 top-level calls (`terrajax/_jit.py`) compile a second tier, so a test
    that straddles that window would see one compilation more.
    """
    import terrajax as tj

    previous = tj.set_compile_mode("throughput")
    yield
    tj.set_compile_mode(previous)
