"""`terrajax report`, compute half: from single-wheel data to a results dictionary.

The application layer's main job. It is the one module (with the CLI) that
uses both `terrajax` and `fitting`: load and validate the logs, fit the soil
with error bars, sweep the fitted model against the data (paper Fig. 5),
compute the slope limits climbing and crossing for the paper's rover
configurations on Earth and the Moon (Table 2 and Fig. 11 analogues, paper
values beside), the traversability map, the sensitivity of each climbing
limit to every fitted soil parameter (exact gradients through the implicit
solves) and the slope-limit uncertainty propagated from the fit covariance.

The slope limits, sensitivities and figure curves beside the paper's values
are `terrajax_app._report_limits`'s. Everything runs in this process, each
step printed with its time; the figure curves' operating points and the map
need only the fitted soil, so a second thread computes them while the sweep
and the slope limits run (their steps then print the wait and the work).
In a cold run that thread first compiles its programs and the crossing
limits' on the initial soil while the fit runs (`_compile_alongside`).
`terrajax_app._report_render` turns the results into the files; they are
staged beside `out_dir` and swapped in as one set (`terrajax_app._outdir`),
so a failure or a kill leaves `out_dir` as it was.
"""

from __future__ import annotations

import sys
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from importlib import resources
from pathlib import Path
from typing import Any
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ._cli_cache import programs_recorded
from ._cli_common import FitRejected
from ._outdir import StagedOutput
from ._progress import Steps
from ._report_results import DEFAULT_LOG, assemble
from ._report_limits import (
    PAPER_TABLE2,
    PAPER_TRAVERSE,
    STEERING,
    climbing_limits,
    crossing_limits,
    figure_curves,
    figure_operating_points,
    model_forces,
    sensitivities,
)

__all__ = [
    "run_report",
    "compute_report",
    "ReportError",
    "DEFAULT_LOG",
    "PAPER_TABLE2",
    "PAPER_TRAVERSE",
]


class ReportError(ValueError):
    """Bad input anywhere in the pipeline (one clear message)."""


def default_log_path() -> Path:
    """Path of the synthetic log shipped inside the package."""
    return Path(str(resources.files("terrajax_app") / "data" / DEFAULT_LOG))


def _load_logs(paths, steps):
    import fitting

    if not paths:
        paths = [default_log_path()]
    logs = []
    with steps.step(f"loading {len(paths)} log(s)") as tick:
        for p in paths:
            try:
                logs.append(fitting.load_log(p))
            except fitting.LogError as err:
                raise ReportError(str(err)) from None
            except FileNotFoundError:
                raise ReportError(f"{p}: no such log file") from None
        tick.done(
            f"loaded {len(logs)} log(s): "
            + ", ".join(f"{lg.name or Path(str(lg.source)).stem} ({lg.n_rows} rows)" for lg in logs)
        )
    return logs


def _check_rows(logs):
    """Enough rows for the fit (checked before any compiling starts)."""
    import fitting

    n_rows = sum(int(lg.n_rows) for lg in logs)
    n_free = len(fitting.DEFAULT_FREE)
    if n_rows < n_free:
        raise ReportError(
            f"{n_rows} log row{'s' if n_rows != 1 else ''}, fewer than the "
            f"{n_free} fitted soil parameters ({', '.join(fitting.DEFAULT_FREE)})"
        )


def _fit(logs, initial, steps, force):
    import fitting

    from ._cli_fit import fit_problems

    with steps.step("fitting the soil") as tick, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", fitting.IdentifiabilityWarning)
        result = fitting.fit_soil(logs if len(logs) > 1 else logs[0], initial=initial)
        tick.done(f"fitted soil: {result.message}; chi2/dof = {result.reduced_chi2:.3g}")
    for w in caught:  # also in the report (fit.identifiability); one line each here
        print(f"warning: {w.message}", file=sys.stderr)
    problems = fit_problems(result)
    if problems and not force:
        raise FitRejected(
            "fit rejected: "
            + "; ".join(problems)
            + ". No report written (--force reports on it anyway)"
        )
    return result, problems


#: The soil the second thread compiles on while the fit runs (any valid soil).
_START = "ishigami2006-regolith"


class _NoProgress:
    def advance(self, n=1):
        pass


def _compile_alongside(submit, soil, rover):
    """Queue on the second thread, while the fit runs, its programs on `soil` and
    the crossing limits' (which the main thread then reuses); answers dropped.

    Three jobs, so that an error or Ctrl-C in the fit cancels the ones not
    started (at most one is left to finish before the process exits). Their
    calls count towards each entry point's `LATENCY_CALLS` (`terrajax._jit`):
    a second report in the same process reaches the throughput tier sooner.
    Measured (`terrajax report --no-cache`, 2-core CPU, session 12): 21.8-22.0
    s in all against 25-28 s; the fit itself takes ~2 s longer. An error in a
    job stays in its unread future: the calls on the fitted soil compile instead.
    """
    import terrajax as tj

    submit(figure_operating_points, soil)
    submit(_traversability_map, soil, rover)
    submit(crossing_limits, soil, "earth", tj.EARTH, _NoProgress())


def _traversability_map(soil, rover):
    import terrajax as tj

    tmap = tj.traversability_map(soil, rover, np.radians(SLOPES_DEG), np.radians(HEADINGS_DEG))
    return tj.TraversabilityMap(*(np.asarray(x) for x in tmap))


@contextmanager
def _alongside():
    """submit(fn, *args) -> a future of (fn(*args), seconds), run on one worker thread.

    The worker computes in float64 as the caller does (JAX's x64 switch is
    per thread). On the way out, work not started is cancelled and running
    work is waited for (after an error in the caller's steps it finishes on
    its own, so that the error is reported at once).
    """

    def timed(fn, *args):
        t0 = time.perf_counter()
        with jax.enable_x64(True):
            out = fn(*args)
        return out, time.perf_counter() - t0

    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="terrajax-report")
    try:
        yield lambda fn, *args: pool.submit(timed, fn, *args)
    except BaseException:
        # An error (or Ctrl-C) in the caller's steps is reported at once; the
        # work still running ends on its own (the interpreter waits for it).
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _canonical(soil):
    """Every field a strongly typed float64 array, so that compiled functions
    warmed up on one soil are reused (cache hits) for another."""
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), soil)


SLOPES_DEG = np.arange(0.0, 40.5, 1.0)
HEADINGS_DEG = np.arange(0.0, 361.0, 10.0)


def compute_report(
    logs=None,
    soil=None,
    rover=None,
    *,
    steps: Steps,
    force: bool = False,
    on_ready: Callable[[dict[str, Any]], Any] | None = None,
) -> dict[str, Any]:
    """Run the whole pipeline in this process; return the results dictionary.

    Args:
        logs: Log CSV paths (default: the shipped synthetic log).
        soil: Soil preset name or TOML; with logs it is the fit's initial
            guess, without logs it replaces the fit.
        rover: Rover TOML or preset name for the map (default: the paper's
            Motor-B, Config-A).
        steps: Where each step is announced and timed.
        force: Report on a fit that `terrajax_app._cli_fit.fit_problems` rejects.
        on_ready: Called on this thread with each part of the results as it
            is computed, ``{"sweep"}`` in the sweep step and ``{"figures"}`` in
            the map step, while the second thread still computes
            (`run_report` draws their figures then); its time is in that
            step's.

    Returns:
        The results (JSON-ready apart from NumPy arrays and non-finite
        floats, which `terrajax_app._cli_common.json_safe` converts).

    Raises:
        ReportError: Bad input anywhere.
        FitRejected: The fit is not trustworthy and `force` is False.
    """
    import terrajax as tj
    from terrajax.io import load_soil

    given_soil = load_soil(soil) if soil is not None else None
    map_rover = _load_rover(rover) if rover is not None else tj.rovers.ishigami2006("B", "A")
    use_default = not logs and given_soil is None
    log_list = _load_logs(logs, steps) if (logs or use_default) else []
    if not log_list:
        steps.step_skipped("no logs: using the given soil as is")

    if log_list:
        _check_rows(log_list)
    with jax.enable_x64(True), _alongside() as alongside:
        if log_list and not programs_recorded():
            # While this thread fits, the second one compiles its programs on the
            # initial soil: a soil's fields are scalars, so the fitted soil's
            # calls below reuse them (their answers on the initial soil are
            # dropped). Not in a warm run, which loads them instead.
            start = _canonical(given_soil if given_soil is not None else tj.soils.get(_START))
            _compile_alongside(alongside, start, map_rover)
        fit, problems = _fit(log_list, given_soil, steps, force) if log_list else (None, [])
        if fit is None:
            steps.step_skipped("no fit")
        fitted = _canonical(fit.soil if fit is not None else given_soil)

        # The figure curves' operating points and the map need the fitted soil
        # only: the second thread computes them while this one sweeps and solves
        # the slope limits. XLA compiles and runs without holding the GIL, so
        # two compilations use both cores (most of a first run is compilation).
        points_job = alongside(figure_operating_points, fitted)
        map_job = alongside(_traversability_map, fitted, map_rover)
        began = steps.k + 1
        with steps.step("sweeping the fitted model (Fig. 5) and the traction at s = 1"):
            sweep, traction = model_forces(fit, fitted, log_list[0] if log_list else None)
            if on_ready is not None:
                on_ready({"sweep": sweep})
        with steps.step(
            "slope limits climbing and crossing, Earth and Moon",
            total=2 * (len(PAPER_TABLE2) + len(STEERING)),
        ) as tick:
            climbing, crossing = [], []
            for name, g in (("earth", tj.EARTH), ("moon", tj.MOON)):
                rows, gradients = climbing_limits(fitted, name, g, tick)
                climbing += rows
                crossing += crossing_limits(fitted, name, g, tick)
                if name == "earth":
                    earth_gradients = gradients
        alongside_s = {}

        def collect(job, label, tick):
            out, alongside_s[label] = job.result()
            tick.done(
                f"{label}: computed alongside steps {began}-{steps.k - 1} "
                f"in {alongside_s[label]:.1f} s"
            )
            return out

        label = "figure curves (Figs. 6/7, 8, 11 analogues)"
        with steps.step(label) as tick:
            points = {**collect(points_job, label, tick), **traction}
            figures = figure_curves(points, climbing, crossing)
        label = f"traversability map, {len(SLOPES_DEG)} slopes x {len(HEADINGS_DEG)} headings"
        with steps.step(label) as tick:
            if on_ready is not None:  # meanwhile, in this step's time
                on_ready({"figures": figures})
            tmap = collect(map_job, label, tick)
        with steps.step(
            "sensitivities and propagated uncertainty",
            total=len(PAPER_TABLE2) if fit is not None else None,
        ) as tick:
            sensitivity = sensitivities(fit, earth_gradients, tick) if fit is not None else []

    results = assemble(fit, fitted, log_list, climbing, crossing, sensitivity, tmap)
    results["sweep"] = sweep
    results["figures"] = figures
    results["fit_problems"] = problems
    results["alongside_s"] = {k: round(v, 3) for k, v in alongside_s.items()}
    results["map"]["rover"] = str(rover) if rover is not None else "ishigami2006 Motor-B Config-A"
    return results


def run_report(
    logs=None, soil=None, rover=None, out_dir="report", *, quiet: bool = False, force: bool = False
) -> dict[str, Any]:
    """Run the pipeline and write report.md, report.html, PNGs and results.json as one set.

    Args:
        logs, soil, rover, force: As for `compute_report`.
        out_dir: Output folder, checked before any work and replaced as a
            whole only when everything succeeded.
        quiet: No step lines and no progress indicator.

    Returns:
        The results dictionary (as written to results.json).

    Raises:
        ReportError, FitRejected: As `compute_report` (nothing is written).
        terrajax_app._outdir.OutputError: `out_dir` cannot be written.
    """
    from ._report_render import render, render_figures

    with StagedOutput(out_dir) as stage:
        if rover is not None:
            _load_rover(rover)  # a bad rover fails now, not after the fit
        steps = Steps(8, quiet=quiet)  # seven compute steps, then writing
        written = []

        def draw(partial):
            # While the second thread computes: the figures' matplotlib time
            # (most of the writing) overlaps with it.
            written.extend(render_figures(partial, stage.path, ("fig5", "fig6", "fig8", "fig11")))

        results = compute_report(logs, soil, rover, steps=steps, force=force, on_ready=draw)
        with steps.step("writing report.html, report.md, results.json and the figures"):
            results["timings_s"] = {label: round(t, 3) for label, t in steps.timings}
            results = render(results, stage.path, written=written)
    print(
        f"wrote {stage.out}/report.html, report.md, results.json and the figures (PNG) "
        f"({time.perf_counter() - steps.t0:.1f} s in all)"
    )
    return results


def _load_rover(spec):
    import terrajax as tj

    if str(spec) in tj.rovers.names():
        return tj.rovers.get(str(spec))
    from terrajax.io import load_rover

    return load_rover(spec)
