"""terrajax's on-disk program cache (`terrajax.set_program_cache`).

A program is written once, loaded without tracing by a fresh cache (as a
second process would: the in-memory table and JAX's caches are cleared), and
gives the same numbers bit for bit. What must never be cached is not: calls
under another trace, closures, non-plain static arguments, programs with
host callbacks, and a turned-off cache writes nothing. The command-line
round trip across processes is in test_cli.py.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import terrajax as tj


@tj.jit
def _scaled_sum(x, scale):
    return jnp.sum(jnp.sin(x) * scale)


def _with_callback(x):
    jax.debug.callback(lambda v: None, x)
    return 2.0 * x


_with_callback_jit = tj.jit(_with_callback)


def _halved(x, mode):
    return x / 2 if mode == "half" else x


_halved_jit = tj.jit(_halved, static_argnames="mode")


def _with_options(x, **options):
    return x * options.get("scale", 1.0)


_with_options_jit = tj.jit(_with_options, static_argnames="scale")


@pytest.fixture
def cache_dir(tmp_path):
    previous = tj.set_program_cache(tmp_path / "programs")
    yield tmp_path / "programs"
    tj.set_program_cache(previous)


def _traces_of(name, fn):
    """fn()'s result and how many times JAX traced the function `name` meanwhile."""
    seen = []

    def listen(event, duration, **kwargs):
        if event.endswith("jaxpr_trace_duration") and kwargs.get("fun_name") == name:
            seen.append(duration)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        out = fn()
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    return out, len(seen)


def _forget_programs(cache_dir):
    """Only the program table: JAX's in-memory compilation cache is kept."""
    tj.set_program_cache(cache_dir)


def _forget(cache_dir):
    """As a new process: nothing compiled in memory (setting the folder forgets its
    loaded programs) or in JAX."""
    tj.set_program_cache(cache_dir)
    jax.clear_caches()


def test_a_cached_program_is_loaded_without_tracing_and_gives_the_same_numbers(cache_dir):
    x = jnp.linspace(0.0, 1.0, 7)
    first, traced = _traces_of("_scaled_sum", lambda: _scaled_sum(x, 3.0))
    assert traced == 1 and len(list(cache_dir.glob("*.program"))) == 1
    _forget(cache_dir)
    again, traced = _traces_of("_scaled_sum", lambda: _scaled_sum(x, 3.0))
    assert traced == 0
    assert float(again) == float(first) == pytest.approx(3.0 * float(np.sum(np.sin(x))), 1e-14)
    # Another shape is another program; a new scale is not (it is traced, not static).
    _scaled_sum(jnp.ones(3), 1.0)
    _scaled_sum(x, 5.0)
    assert len(list(cache_dir.glob("*.program"))) == 2


def test_a_static_argument_is_part_of_the_key(cache_dir):
    assert float(_halved_jit(4.0, mode="half")) == 2.0
    assert float(_halved_jit(4.0, mode="same")) == 4.0
    _forget(cache_dir)
    assert float(_halved_jit(4.0, mode="same")) == 4.0
    assert float(_halved_jit(4.0, mode="half")) == 2.0
    assert float(_halved_jit(4.0, "same")) == 4.0  # positionally: the same program
    assert len(list(cache_dir.glob("*.program"))) == 2


def test_an_unreadable_file_is_compiled_again_and_replaced(cache_dir):
    x = jnp.arange(4.0)
    expected = float(_scaled_sum(x, 2.0))
    (path,) = cache_dir.glob("*.program")
    path.write_bytes(b"not a program")
    _forget(cache_dir)
    out, traced = _traces_of("_scaled_sum", lambda: _scaled_sum(x, 2.0))
    assert float(out) == expected and traced == 1
    assert path.read_bytes() != b"not a program"


def test_what_must_not_be_cached_is_not(cache_dir):
    # A host callback refers to this process's Python objects.
    assert float(_with_callback_jit(1.5)) == 3.0
    # A closure has no stable name; a plain jax.jit is never touched.
    scale = 4.0
    assert float(tj.jit(lambda x: x * scale)(2.0)) == 8.0
    # Under a caller's trace the function is staged, not looked up.
    assert float(jax.jit(lambda x: _scaled_sum(x, 1.0))(jnp.zeros(2))) == 0.0
    # **kwargs: a static name inside them would not be in the key.
    assert float(_with_options_jit(2.0, scale=3.0)) == 6.0
    assert float(_with_options_jit(2.0, scale=5.0)) == 10.0
    # jax.disable_jit(): op by op, as plain jit.
    with jax.disable_jit():
        assert float(_scaled_sum(jnp.zeros(3), 1.0)) == 0.0
    assert not cache_dir.exists() or not any(cache_dir.iterdir())


def test_off_writes_nothing(tmp_path):
    previous = tj.set_program_cache(None)
    try:
        assert tj.program_cache_dir() is None
        _scaled_sum(jnp.ones(5), 1.0)
    finally:
        tj.set_program_cache(previous)
    assert not any(tmp_path.iterdir())


def test_a_program_from_jax_s_own_caches_is_never_stored_broken(tmp_path):
    """The contact kernel (`forces_at_sinkage`). An executable that JAX loaded from
    its persistent cache (on in this suite) re-serialises without its code, and
    JAX's in-memory cache hands it back to a later compile without any event. Both
    routes must end in a program that loads and gives the same numbers bit for bit:
    such a compile is redone past JAX's caches before it is stored."""
    soil, wheel = tj.soils.get("ishigami2006-regolith"), tj.Wheel(0.09, 0.11)
    args = (soil, wheel, 0.01, np.linspace(-0.5, 0.9, 5), 0.2)
    previous = tj.set_program_cache(None)
    try:
        first = tj.forces_at_sinkage(*args)  # plain jit: JAX's persistent cache has it now
        jax.clear_caches()
        tj.forces_at_sinkage(*args)  # loaded from JAX's persistent cache, kept in memory
        _forget_programs(tmp_path / "one")  # JAX's in-memory cache is kept
        via_memory = tj.forces_at_sinkage(*args)
        _forget(tmp_path / "two")
        via_disk = tj.forces_at_sinkage(*args)
        for folder in ("one", "two"):
            assert any((tmp_path / folder).glob("*.program"))
            _forget(tmp_path / folder)
            again = tj.forces_at_sinkage(*args)
            for out in (via_memory, via_disk, again):
                for a, b in zip(jax.tree_util.tree_leaves(first), jax.tree_util.tree_leaves(out)):
                    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    finally:
        tj.set_program_cache(previous)


def test_the_folder_keeps_to_its_budget_least_recently_used_first(tmp_path):
    """After each write the least recently used programs go until the folder fits;
    a load counts as a use, and the program just written always stays."""
    import os

    folder = tmp_path / "programs"
    previous = tj.set_program_cache(folder, max_bytes=None)

    def written(n):
        before = set(folder.glob("*.program")) if folder.exists() else set()
        _scaled_sum(jnp.ones(n), 2.0)
        (new,) = set(folder.glob("*.program")) - before
        return new

    try:
        a, b = written(3), written(4)
        os.utime(a, (1e9, 1e9))  # a used long ago, b after it
        os.utime(b, (1.1e9, 1.1e9))
        budget = int(2.5 * max(a.stat().st_size, b.stat().st_size))
        tj.set_program_cache(folder, max_bytes=budget)
        c = written(5)  # three programs do not fit: a, the oldest, goes
        assert not a.exists() and b.exists() and c.exists()
        os.utime(c, (1.2e9, 1.2e9))  # still in the past: a load must move b after it
        jax.clear_caches()
        tj.set_program_cache(folder, max_bytes=budget)  # forget loaded programs
        np.testing.assert_allclose(_scaled_sum(jnp.ones(4), 2.0), 8 * np.sin(1.0), rtol=1e-15)
        assert b.stat().st_mtime > c.stat().st_mtime  # the load refreshed b
        d = written(6)
        assert b.exists() and d.exists() and not c.exists()
        tj.set_program_cache(folder, max_bytes=0)
        e = written(7)  # over any budget on its own, and still kept
        assert sorted(folder.glob("*.program")) == [e]
        with pytest.raises(ValueError, match="max_bytes=-1"):
            tj.set_program_cache(folder, max_bytes=-1)
    finally:
        tj.set_program_cache(previous)


def test_preloaded_programs_are_served_from_memory(cache_dir):
    x = jnp.linspace(0.0, 1.0, 5)
    first = float(_scaled_sum(x, 2.0))
    float(_halved_jit(4.0, mode="half"))
    used = tj.used_programs()
    assert len(used) == 2 and len(set(used)) == 2  # in the order of first use
    assert used[0] != used[1]
    _forget(cache_dir)
    assert tj.used_programs() == []
    # Unknown keys (another version's programs) and what is not a key are
    # skipped, nothing raised.
    tj.preload_programs(["0" * 64, "../" + used[0], "x\0y", 7, *used]).join()
    for path in cache_dir.glob("*.program"):
        path.unlink()
    # Served from memory: nothing traced, nothing compiled (a compile would be stored).
    again, traced = _traces_of("_scaled_sum", lambda: float(_scaled_sum(x, 2.0)))
    assert traced == 0 and again == first
    assert float(_halved_jit(4.0, mode="half")) == 2.0
    assert not list(cache_dir.glob("*.program"))
    assert tj.used_programs() == used


def test_the_stamp_covers_the_packages_named():
    assert tj.program_cache_stamp() == tj.program_cache_stamp()
    assert tj.program_cache_stamp() != tj.program_cache_stamp("terrajax_app")
    with jax.enable_x64(not jax.config.jax_enable_x64):  # the calling thread's float64 mode
        other = tj.program_cache_stamp()
    assert other != tj.program_cache_stamp()


@tj.jit
def _cubed_sum(x):
    return jnp.sum(jnp.cos(x) ** 3)


def test_threads_calling_a_new_program_at_once_compile_it_once(cache_dir):
    """The parts of a batch (`terrajax._threads`) reach a new program together:
    one thread compiles it, the others wait for it instead of compiling it too."""
    import threading
    from concurrent.futures import ThreadPoolExecutor

    x = jnp.linspace(0.0, 1.0, 11)
    start = threading.Barrier(4)

    def call(_):
        start.wait()
        return float(_cubed_sum(x))

    def run():
        with ThreadPoolExecutor(4) as pool:
            return list(pool.map(call, range(4)))

    compiles = []

    def listen(event, duration, **kwargs):
        if event.endswith("backend_compile_duration"):
            compiles.append(duration)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        outs = run()
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert len(compiles) == 1
    assert outs == [outs[0]] * 4
    assert outs[0] == pytest.approx(float(np.sum(np.cos(np.asarray(x)) ** 3)), rel=1e-14)
    assert len(list(cache_dir.glob("*.program"))) == 1
