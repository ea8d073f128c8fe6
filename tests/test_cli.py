"""Command-line entry points: outputs exist, numbers match the API, errors are one line."""

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

import terrajax as tj
from terrajax_app import cli

SMALL_LOG = Path(__file__).resolve().parent.parent / "fitting/data/cmu_k10mini/smooth.csv"


def test_sweep_writes_csv_and_png(tmp_path):
    config = tmp_path / "sweep.toml"
    config.write_text(
        "[sweep]\nslip_steps = 3\nangle_steps = 2\nangle_max_deg = 10.0\n"
        '[soil]\npreset = "wong-dry-sand"\nc = 500.0\n'
    )
    out = tmp_path / "out"
    assert cli.main(["sweep", "--config", str(config), "--load", "50", "--out", str(out)]) == 0
    rows = list(csv.DictReader(open(out / "sweep.csv")))
    assert len(rows) == 6 and {r["status"] for r in rows} == {"successful"}
    assert (out / "fig5.png").stat().st_size > 1000
    soil = tj.soils.get("wong-dry-sand").replace(c=500.0)
    last = rows[-1]
    direct = tj.wheel_forces(
        soil,
        tj.Wheel(radius=0.09, width=0.11),
        50.0,
        float(last["slip"]),
        math.radians(float(last["slip_angle_deg"])),
    )
    assert float(last["drawbar_pull_n"]) == pytest.approx(float(direct.drawbar_pull), rel=1e-9)


def test_explicit_flags_override_the_config_file(tmp_path):
    """Precedence: an explicit flag > the --config file > the built-in default."""
    config = tmp_path / "sweep.toml"
    config.write_text(
        "[sweep]\nslip_steps = 4\nangle_steps = 3\nload = 40.0\n"
        '[soil]\npreset = "wong-dry-sand"\n[wheel]\nradius_m = 0.1\n'
        "width_m = 0.2\n"
    )
    out = tmp_path / "out"
    assert (
        cli.main(
            [
                "sweep",
                "--config",
                str(config),
                "--slip-steps",
                "2",
                "--soil",
                "ishigami2006-regolith",
                "--width",
                "0.15",
                "--out",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    rows = list(csv.DictReader(open(out / "sweep.csv")))
    # slip_steps from the flag (2), angle_steps and load from the file (3, 40 N),
    # the slip range from the defaults (0 to 0.8).
    assert len(rows) == 2 * 3
    assert {float(r["load_n"]) for r in rows} == {40.0}
    assert sorted({float(r["slip"]) for r in rows}) == [0.0, 0.8]
    # --soil beats [soil]; --width beats [wheel]'s width, whose radius stays.
    last = rows[-1]
    direct = tj.wheel_forces(
        tj.soils.get("ishigami2006-regolith"),
        tj.Wheel(radius=0.1, width=0.15),
        40.0,
        float(last["slip"]),
        math.radians(float(last["slip_angle_deg"])),
    )
    assert float(last["drawbar_pull_n"]) == pytest.approx(float(direct.drawbar_pull), rel=1e-9)


def test_errors_are_one_line_with_exit_code_2(tmp_path, capsys):
    assert cli.main(["sweep", "--soil", "no-such-soil", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no-such-soil" in err
    bad = tmp_path / "bad.toml"
    bad.write_text("[sweep]\nslips = 3\n")
    assert cli.main(["sweep", "--config", str(bad), "--out", str(tmp_path / "out")]) == 2
    assert "unknown [sweep] key 'slips'" in capsys.readouterr().err


@pytest.mark.slow
def test_limits_prints_table_and_map(tmp_path, capsys):
    rover = tmp_path / "rover.toml"
    rover.write_text('[rover]\npreset = "ishigami2006-motora-configa"\ncg_shift_m = [0.03, 0.0]\n')
    out = tmp_path / "lim"
    assert (
        cli.main(
            [
                "limits",
                "--rover",
                str(rover),
                "--heading-deg",
                "0",
                "--map-max-slope-deg",
                "10",
                "--map-heading-step-deg",
                "90",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "mobility" in text and (out / "map.png").exists()
    expected = tj.max_slope(
        tj.soils.get("ishigami2006-regolith"), tj.rovers.ishigami2006("A", "A", cg_shift=0.03)
    )
    assert f"{np.degrees(float(expected.slope)):.2f}" in text


# --------------------------------------------------------------------------- flags, --out


def test_global_flags_before_or_after_the_command():
    parser = cli.build_parser()
    for argv in (["--no-cache", "-q", "sweep"], ["sweep", "--no-cache", "--quiet"]):
        args = parser.parse_args(argv)
        assert args.no_cache is True and args.quiet is True, argv
    args = parser.parse_args(["limits"])
    assert args.no_cache is False and args.quiet is False


@pytest.mark.parametrize("command", [["sweep"], ["limits"], ["report"], ["fit", str(SMALL_LOG)]])
def test_unwritable_out_fails_first_in_one_line(tmp_path, capsys, command):
    afile = tmp_path / "taken"
    afile.write_text("not a folder")
    for out, why in ((afile, "exists and is not a folder"), (afile / "sub", "is not a folder")):
        assert cli.main(command + ["--out", str(out)]) == 2
        captured = capsys.readouterr()
        assert captured.err.count("\n") == 1 and why in captured.err
        assert "Traceback" not in captured.err
        assert captured.out == ""  # not one step started: the check came before any work
    assert afile.read_text() == "not a folder"


def _tiny_log(folder, rows):
    log = folder / "tiny.csv"
    log.write_text(
        "slip,slip_angle_deg,load_n,drawbar_pull_n\n"
        + "".join(f"{0.1 * (i + 1)},0,50,{3 + i}\n" for i in range(rows))
    )
    (folder / "tiny.toml").write_text("radius_m = 0.09\nwidth_m = 0.11\n")
    return log


def test_fit_with_fewer_rows_than_parameters_is_a_user_error(tmp_path, capsys):
    log = _tiny_log(tmp_path, 3)
    out = tmp_path / "fit"
    assert cli.main(["fit", str(log), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "3 rows selected, fewer than the 9 free parameters" in err
    assert not out.exists() and [p.name for p in tmp_path.iterdir() if "fit." in p.name] == []


def test_fit_problems_judged_on_the_numbers():
    from types import SimpleNamespace

    from terrajax_app._cli_fit import MAX_REDUCED_CHI2, fit_problems

    good = SimpleNamespace(
        converged=True,
        message="converged in 9 iterations",
        cost=3.0,
        reduced_chi2=1.1,
        failed_rows=0,
        n_rows=40,
    )
    assert fit_problems(good) == []
    # "Converged" at a non-finite cost (a fit that failed everywhere) is rejected.
    inf = SimpleNamespace(**{**vars(good), "cost": math.inf, "reduced_chi2": math.inf})
    assert any("cost is inf" in p for p in fit_problems(inf))
    absurd = SimpleNamespace(**{**vars(good), "reduced_chi2": 2 * MAX_REDUCED_CHI2})
    assert any("chi2/dof = 200 > 100" in p for p in fit_problems(absurd))
    stuck = SimpleNamespace(**{**vars(good), "converged": False, "message": "100 iterations"})
    assert fit_problems(stuck) == ["did not converge (100 iterations)"]


# --------------------------------------------------------------------------- progress


class _Tty:
    def __init__(self):
        self.parts = []

    def write(self, text):
        self.parts.append(text)

    def flush(self):
        pass

    def isatty(self):
        return True


def test_progress_live_only_on_a_terminal_and_not_quiet(capsys):
    import time

    from terrajax_app._progress import Steps

    tty = _Tty()
    steps = Steps(2, stream=tty)
    with steps.step("counting", total=3) as tick:
        for _ in range(3):
            tick.advance()
        time.sleep(0.6)  # the indicator redraws every 0.25 s
    text = "".join(tty.parts)
    assert "\r\033[K[1/2] counting  3/3" in text
    assert text.endswith("[1/2] counting (0.6 s)\n")
    steps = Steps(1)  # stdout captured by pytest: not a terminal
    with steps.step("piped") as tick:
        tick.done("piped, done")
        time.sleep(0.3)
    assert capsys.readouterr().out == "[1/1] piped, done (0.3 s)\n"
    quiet = _Tty()
    with Steps(1, quiet=True, stream=quiet).step("silent"):
        time.sleep(0.3)
    assert quiet.parts == []


# --------------------------------------------------------------------------- cache


def test_cache_location_rules(tmp_path):
    from terrajax_app._cli_cache import default_cache_dir, resolve_cache_dir

    home = Path.home()
    assert default_cache_dir({}) == home / ".cache" / "terrajax"
    assert default_cache_dir({"XDG_CACHE_HOME": "/x/cache"}) == Path("/x/cache/terrajax")
    assert default_cache_dir({"XDG_CACHE_HOME": "relative"}) == home / ".cache" / "terrajax"
    assert resolve_cache_dir(True, {"TERRAJAX_CACHE_DIR": "/c"}) is None
    assert resolve_cache_dir(False, {"TERRAJAX_NO_CACHE": "1"}) is None
    assert resolve_cache_dir(False, {"TERRAJAX_NO_CACHE": "0"}, None) == default_cache_dir({})
    assert resolve_cache_dir(False, {"TERRAJAX_CACHE_DIR": "/c"}, "/jax") == Path("/c")
    assert resolve_cache_dir(False, {}, "/jax") == Path("/jax")


def test_cli_restores_the_callers_jax_configuration(tmp_path):
    import jax
    import terrajax as tj

    def settings():
        return (
            jax.config.jax_compilation_cache_dir,
            jax.config.jax_enable_compilation_cache,
            jax.config.jax_persistent_cache_min_compile_time_secs,
            jax.config.jax_compilation_cache_max_size,
            tj.program_cache_dir(),
            tj.program_cache_max_bytes(),
        )

    previous = tj.set_program_cache(tmp_path / "callers_programs", max_bytes=12345)
    try:
        before = settings()
        assert cli.main(["--no-cache", "sweep", "--soil", "nope", "--out", str(tmp_path)]) == 2
        assert cli.main(["sweep", "--soil", "nope", "--out", str(tmp_path)]) == 2
        assert settings() == before
    finally:
        tj.set_program_cache(previous)


def _sweep_process(out, env, *extra):
    import subprocess
    import sys

    cmd = [
        sys.executable,
        "-m",
        "terrajax_app.cli",
        "sweep",
        "--slip-steps",
        "3",
        "--angle-steps",
        "2",
        "--angle-max-deg",
        "10",
        "--out",
        str(out),
        *extra,
    ]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return (out / "sweep.csv").read_bytes()


def test_second_process_reads_the_cache_and_gives_the_same_numbers(tmp_path, cache_env):
    cache = tmp_path / "cache"
    # Every compilation written (the sweep's compiles in 0.5-0.65 s under the
    # suite's XLA flags, around the command line's 0.5 s threshold).
    env = dict(
        cache_env, TERRAJAX_CACHE_DIR=str(cache), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0"
    )
    # An entry written without a size budget (no access-time file): with one,
    # JAX's cache refused every later write until the command line gave it one.
    cache.mkdir()
    (cache / "jit_old-0123-cache").write_bytes(b"an older entry")
    first = _sweep_process(tmp_path / "a", env)
    assert (cache / "jit_old-0123-atime").read_bytes() == (
        cache / "jit_old-0123-cache"
    ).stat().st_mtime_ns.to_bytes(8, "little")
    entries = {p.name: p.stat().st_mtime_ns for p in cache.iterdir()}
    assert len(list(cache.glob("*-cache"))) > 1, "JAX's cache wrote nothing"
    # terrajax's program cache (the compiled entry points, loaded without tracing),
    # with the list of the command's programs that the next run preloads.
    assert any((cache / "programs").glob("*.program"))
    manifest = json.loads((cache / "programs" / "manifest-sweep.json").read_text())
    assert len(manifest["stamp"]) == 64  # `terrajax.program_cache_stamp` of that process
    assert manifest["keys"] == sorted(manifest["keys"])
    assert any((cache / "programs" / f"{k}.program").exists() for k in manifest["keys"])
    second = _sweep_process(tmp_path / "b", env)
    assert second == first
    # Nothing recompiled: a compiled function would have been written again.
    assert {p.name: p.stat().st_mtime_ns for p in cache.iterdir()} == entries


def test_access_times_are_added_only_where_missing(tmp_path):
    from terrajax_app._cli_cache import add_missing_access_times

    (tmp_path / "a-cache").write_bytes(b"a")
    (tmp_path / "b-cache").write_bytes(b"b")
    (tmp_path / "b-atime").write_bytes((7).to_bytes(8, "little"))  # JAX's own: kept
    # An entry gone between the listing and its stat (a dangling link here):
    # skipped, the others still done.
    (tmp_path / "0-cache").symlink_to(tmp_path / "evicted")
    assert add_missing_access_times(tmp_path) == 1
    assert not (tmp_path / "0-atime").exists()
    mtime = (tmp_path / "a-cache").stat().st_mtime_ns
    assert (tmp_path / "a-atime").read_bytes() == mtime.to_bytes(8, "little")
    assert (tmp_path / "b-atime").read_bytes() == (7).to_bytes(8, "little")
    assert add_missing_access_times(tmp_path) == 0
    assert add_missing_access_times(tmp_path / "absent") == 0


def test_a_manifest_of_other_code_or_malformed_preloads_nothing(tmp_path):
    from terrajax_app._cli_cache import _read_manifest, _write_manifest

    path = tmp_path / "programs" / "manifest-x.json"
    _write_manifest(path, "stamp-a", ["a" * 64, "b" * 64])
    assert _read_manifest(path, "stamp-a") == ["a" * 64, "b" * 64]
    assert _read_manifest(path, "stamp-b") == []  # another version's programs
    assert not [p for p in path.parent.iterdir() if p.name.startswith(".")]  # no temporary left
    for text in ("[", "[1, 2]", '{"stamp": "stamp-a", "keys": 3}', "[" * 100000 + "]" * 100000):
        path.write_text(text)
        assert _read_manifest(path, "stamp-a") == []
    assert _read_manifest(tmp_path / "absent.json", "stamp-a") == []


def test_no_cache_writes_nothing(tmp_path, cache_env):
    cache = tmp_path / "cache"
    env = dict(cache_env, TERRAJAX_CACHE_DIR=str(cache))
    # One process (TERRAJAX_NO_CACHE=1 takes the same path: test_cache_location_rules).
    _sweep_process(tmp_path / "a", env, "--no-cache")
    assert not cache.exists() or not any(cache.iterdir())


@pytest.mark.slow
def test_fit_of_random_numbers_is_rejected_and_writes_nothing(tmp_path, capsys):
    rng = np.random.default_rng(14)
    log = tmp_path / "noise.csv"
    rows = [
        f"{s:.4f},{b:.1f},{w:.2f},{fx:.3f},{fy:.3f}"
        for s, b, w, fx, fy in zip(
            rng.uniform(0, 0.8, 60),
            rng.choice([0.0, 10.0, 20.0], 60),
            rng.uniform(40, 60, 60),
            rng.uniform(-40, 40, 60),
            rng.uniform(-40, 40, 60),
        )
    ]
    log.write_text(
        "slip,slip_angle_deg,load_n,drawbar_pull_n,side_force_n\n" + "\n".join(rows) + "\n"
    )
    (tmp_path / "noise.toml").write_text("radius_m = 0.09\nwidth_m = 0.11\n")
    out = tmp_path / "fit"
    assert cli.main(["fit", str(log), "--starts", "1", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "fit rejected:" in err and "Nothing written" in err
    assert not out.exists()
    forced = tmp_path / "forced"
    assert cli.main(["fit", str(log), "--starts", "1", "--force", "--out", str(forced)]) == 1
    assert json.loads((forced / "fit.json").read_text())["accepted"] is False
    assert "REJECTED" in (forced / "soil.toml").read_text()


def test_importing_changes_no_process_configuration():
    import os
    import subprocess
    import sys

    code = (
        "import os, jax, terrajax, terrajax_app.cli, fitting\n"
        "c = jax.config\n"
        "print(os.environ.get('XLA_FLAGS'), c.jax_compilation_cache_dir, c.jax_enable_x64,\n"
        "      c.jax_persistent_cache_min_compile_time_secs)"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith(("XLA_", "JAX_"))}
    done = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["None", "None", "False", "1.0"]
