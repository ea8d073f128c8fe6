"""The architecture holds: import arrows point one way, each constant has one home.

Parsed with `ast`, not by importing, so lazy imports inside functions count
too. The floors (docs/architecture.md): `terrajax` (physics) imports nothing
above it; `fitting` uses terrajax's public names only; `terrajax_app` (the
application) is the only package that uses both; benchmarks, scripts and tests
use public names, apart from the white-box exceptions listed below with the
reason each must see an internal. The application's own tests (test_cli,
test_outdir, test_report) import its modules directly: its only API is the
command line, and they test the pieces behind it.
"""

from __future__ import annotations

import ast
import dataclasses
import sys
from pathlib import Path

import pytest

import terrajax as tj

ROOT = Path(__file__).resolve().parent.parent

#: (file, private module) pairs allowed outside their package, and why.
WHITE_BOX = {
    ("tests/test_fit_chunks.py", "fitting._core"): "chunked normal equations vs one "
    "Jacobian; the compiled fit's cache size",
    ("tests/test_fit_chunks.py", "fitting._fit"): "that a batch was fitted on threads",
    ("tests/test_fit_chunks.py", "fitting._rows"): "builds the padded rows the core takes",
    ("tests/test_fit_chunks.py", "fitting._transforms"): "the transformed parameter space",
    ("tests/test_fit_extensions.py", "fitting._transforms"): "transform kinds and boxes "
    "of the extension fields",
    ("tests/test_fit_design.py", "fitting._design"): "the start layouts in transformed space",
    ("tests/test_fit_design.py", "fitting._start"): "the start centre of switched-on fields",
    ("tests/test_fit_design.py", "fitting._transforms"): "maps a start back to a soil",
    ("tests/test_fit_design.py", "fitting._options"): "how the default plan fills the open options",
    ("tests/test_fit_design.py", "fitting._core"): "the winner rule of the multi-start loop "
    "on a two-minimum objective",
    ("tests/test_batch_threads.py", "terrajax._buckets"): "that a batch ran in parts; "
    "its bucket step",
    ("tests/test_batch_threads.py", "terrajax._sweep"): "that a sweep ran in parts",
    ("tests/test_batch_threads.py", "terrajax._threads"): "the cgroup quota on a fake tree",
    ("tests/test_fit.py", "fitting._synth"): "shrinks the piece size to test pieces",
    ("tests/test_fastmath.py", "terrajax._fastmath"): "each per-node function against "
    "libm on its stated range (internal: the kernel's building blocks)",
    ("tests/test_contact.py", "terrajax._wheel_forces"): "the compiled kernel's cache size "
    "(shape buckets)",
    ("tests/test_contact.py", "terrajax._materialize"): "the one-trip loop's values at "
    "NaN and infinite trip seeds (internal: no public use)",
    ("tests/test_limits.py", "terrajax._force_balance"): "counts kernel traces per solver",
    ("tests/test_limits.py", "terrajax._climb"): "counts kernel traces per solver",
    ("tests/test_limits.py", "terrajax._crossing"): "counts kernel traces per solver",
    ("tests/test_limits.py", "terrajax._traversability"): "counts kernel traces per solver",
    ("tests/test_limits.py", "terrajax._design"): "the compiled design loop's cache size",
    ("tests/test_compile_mode.py", "terrajax._jit"): "which tier's compiled function "
    "each call used (their cache sizes), and the tier's call count",
    ("benchmarks/bench_fit.py", "fitting._core"): "times jacfwd vs linearize+vmap inside it",
    ("benchmarks/bench_fit.py", "fitting._rows"): "times jacfwd vs linearize+vmap inside it",
    ("benchmarks/bench_fit.py", "fitting._transforms"): "times jacfwd vs linearize+vmap",
    # Compile and run time of each limit solver on its own (issue 13 reworks these).
    ("benchmarks/bench_limits.py", "terrajax._climb"): "times the solver stage alone",
    ("benchmarks/bench_limits.py", "terrajax._crossing"): "times the solver stage alone",
    ("benchmarks/bench_limits.py", "terrajax._design"): "times the solver stage alone",
    ("benchmarks/bench_limits.py", "terrajax._traversability"): "times the solver stage alone",
    ("benchmarks/bench_limits.py", "terrajax._limits"): "the layout before the split",
    ("benchmarks/bench_solvers.py", "terrajax._force_balance"): "the operating point's own "
    "residual (balance_residual, not re-exported), handed to optimistix",
}

PACKAGES = ("terrajax", "fitting", "terrajax_app")


def _files(*folders: str) -> list[Path]:
    return sorted(p for f in folders for p in (ROOT / f).rglob("*.py"))


def _imports(path: Path) -> list[str]:
    """Every module `path` imports (anywhere in it), as dotted names.

    ``from pkg import name`` yields ``pkg.name`` (a submodule or not: the
    arrows only care whether it is private), relative imports are resolved
    against the file's package, and attribute access ``alias._private`` on an
    imported package or module counts as importing ``pkg._private``.
    """
    tree = ast.parse(path.read_text(), filename=str(path))
    rel = path.relative_to(ROOT).with_suffix("")
    package = ".".join(rel.parts[:-1])
    out, aliases = [], {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                out.append(a.name)
                aliases[a.asname or a.name.split(".")[0]] = (
                    a.name if a.asname else a.name.split(".")[0]
                )
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([node.module] if node.module else []))
            for a in node.names:
                out.append(f"{base}.{a.name}")
                where = ROOT.joinpath(*base.split("."), a.name)
                if base in PACKAGES and (where.is_dir() or where.with_suffix(".py").exists()):
                    aliases[a.asname or a.name] = f"{base}.{a.name}"  # a module
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id in aliases
            and node.attr.startswith("_")
            and not node.attr.startswith("__")
        ):
            out.append(f"{aliases[node.value.id]}.{node.attr}")
    return out


def _private(module: str, package: str) -> bool:
    parts = module.split(".")
    return parts[0] == package and any(
        p.startswith("_") and not p.startswith("__") for p in parts[1:]
    )


def _top(module: str) -> str:
    return module.split(".")[0]


def test_physics_imports_nothing_above_it():
    bad = [
        (str(p.relative_to(ROOT)), m)
        for p in _files("terrajax")
        for m in _imports(p)
        if _top(m) in ("fitting", "terrajax_app", "benchmarks")
    ]
    assert not bad, bad


def test_fitting_uses_the_public_physics_only():
    bad = [
        (str(p.relative_to(ROOT)), m)
        for p in _files("fitting")
        for m in _imports(p)
        if _private(m, "terrajax") or _top(m) == "terrajax_app"
    ]
    assert not bad, bad


def test_the_application_uses_public_names_of_both():
    bad = [
        (str(p.relative_to(ROOT)), m)
        for p in _files("terrajax_app")
        for m in _imports(p)
        if _private(m, "terrajax") or _private(m, "fitting")
    ]
    assert not bad, bad


def test_benchmarks_scripts_tests_use_public_names_or_listed_exceptions():
    seen, bad = set(), []
    for p in _files("benchmarks", "scripts", "tests"):
        name = str(p.relative_to(ROOT))
        for m in _imports(p):
            if _private(m, "terrajax") or _private(m, "fitting"):
                private = ".".join(m.split(".")[:2])
                if (name, private) in WHITE_BOX:
                    seen.add((name, private))
                else:
                    bad.append((name, m))
    assert not bad, (
        f"private names used outside their package (list them in WHITE_BOX "
        f"with a reason, or publish them): {bad}"
    )
    assert seen == set(WHITE_BOX), f"stale WHITE_BOX entries: {set(WHITE_BOX) - seen}"


def test_conftest_does_not_import_the_application():
    mods = _imports(ROOT / "tests" / "conftest.py")
    assert not [m for m in mods if _top(m) == "terrajax_app"], mods


def test_the_checker_sees_lazy_relative_and_attribute_imports(tmp_path, monkeypatch):
    """The parser itself: a lazy import inside a function, a relative import and
    `tj._x` attribute access are all found (else the arrow tests could not fail)."""
    pkg = tmp_path / "terrajax"
    pkg.mkdir()
    f = pkg / "_probe.py"
    f.write_text(
        "import terrajax as tj\nfrom . import _contact\n"
        "def g():\n    import fitting\n    return tj._rover.x\n"
    )
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    found = _imports(f)
    assert "fitting" in found
    assert "terrajax._contact" in found
    assert "terrajax._rover" in found


# ----------------------------------------------------------------- one home each


def test_every_soil_field_has_its_unit():
    """Units live on the `Soil` fields; I/O and fitting read them from there."""
    units = tj.Soil.units()
    assert list(units) == [f.name for f in dataclasses.fields(tj.Soil)]
    assert all(units.values()), [k for k, u in units.items() if not u]
    assert units["c"] == "Pa" and units["phi"] == "rad" and units["kx1"] == "m/rad"
    text = tj.io.soil_to_toml(tj.soils.get("ishigami2006-regolith"))
    for name, unit in units.items():
        assert f"  # {unit}" in next(
            li for li in text.splitlines() if li.startswith(f"{name} = ")
        ), name


def test_gravity_presets_and_names():
    assert tj.EARTH == 9.80665 and tj.MOON == 1.62 and tj.MARS == 3.71
    assert tj.gravity_from_name("Moon") == tj.MOON
    assert tj.gravity_from_name("3.5") == 3.5 and tj.gravity_from_name(2) == 2.0
    with pytest.raises(ValueError, match="'jupiter'"):
        tj.gravity_from_name("jupiter")
    assert tj.rovers.ishigami2006().gravity == tj.EARTH


def test_results_codes_carry_their_messages():
    assert [int(r) for r in tj.RESULTS] == list(range(len(tj.RESULTS)))
    for r in tj.RESULTS:
        assert isinstance(r.message, str) and len(r.message) > 10, r
    assert tj.RESULTS(2) is tj.RESULTS.load_exceeds_capacity
    assert "radius" in tj.RESULTS.load_exceeds_capacity.message


def test_paper_values_have_one_home():
    """The report and the §5 script read the paper's numbers from `terrajax.paper`."""
    from terrajax_app import _report

    assert _report.PAPER_TABLE2 is tj.paper.TABLE2
    assert tj.paper.TABLE2[("A", "B")] == (19.0, "mobility")
    assert set(tj.paper.TRAVERSE) == set(tj.paper.TRAVERSE_STEERING_DEG)
    script = (ROOT / "scripts" / "paper_section5.py").read_text()
    assert "paper.TABLE2" in script and "14.0" not in script


def test_the_version_has_one_home():
    """`terrajax.__version__` is the installed metadata, whose one source is pyproject.toml."""
    import tomllib
    from importlib import metadata

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert tj.__version__ == metadata.version("terrajax") == project["version"]
    assert project["version"] not in (ROOT / "terrajax" / "__init__.py").read_text()
