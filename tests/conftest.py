"""Test-wide settings: XLA's loop options, float64, strict dtype promotion, the persistent
compilation cache.

The library never flips these; tests and the CLI do (jaxsync.runtime.setup_jax).
"""
import os
from pathlib import Path

from jaxsync.runtime import setup_jax, with_loop_flags

# before jax is imported: the loop options the CLI runs with (jaxsync.runtime.LOOP_FLAGS), so
# that in-process results are the CLI's bit for bit
os.environ["XLA_FLAGS"] = with_loop_flags(os.environ.get("XLA_FLAGS", ""))

import jax  # noqa: E402
import pytest  # noqa: E402

setup_jax()      # float64 and the persistent compilation cache, as the CLI does
jax.config.update("jax_numpy_dtype_promotion", "strict")


class FakeKeyValueClient:
    """The three calls of jax.distributed's key-value client that jaxsync.sweep.multihost uses,
    with the runtime's semantics: ``key_value_set`` refuses to overwrite a key (the runtime's
    default, allow_overwrite=False), ``key_value_dir_get`` returns [] for an empty prefix,
    ``blocking_key_value_get`` raises when the key does not come (here: at once)."""

    def __init__(self):
        self.kv = {}

    def key_value_set(self, key, value, allow_overwrite=False):
        if key in self.kv and not allow_overwrite:
            raise RuntimeError(f"ALREADY_EXISTS: {key}")
        self.kv[key] = value

    def key_value_dir_get(self, prefix):
        return sorted((k, v) for k, v in self.kv.items() if k.startswith(prefix))

    def blocking_key_value_get(self, key, timeout_ms):
        if key not in self.kv:
            raise RuntimeError(f"DEADLINE_EXCEEDED: {key}")
        return self.kv[key]


@pytest.fixture
def fake_kv(monkeypatch):
    """A fake key-value store in place of jax.distributed's (the test sets the process
    count and index it plays)."""
    from jaxsync.sweep import multihost
    client = FakeKeyValueClient()
    monkeypatch.setattr(multihost, "kv_client", lambda: client)
    return client


# ------------------------------------------------------------------- the fast subset
#: `python -m pytest -m "not slow"` is the subset to run while working (aim: under 3 minutes
#: with warm caches on a 2-core machine); CI runs everything. Slow: whole sweeps in
#: subprocesses (kill/resume, signals, multi-host, bitwise over chunk sizes and devices), the
#: paper's experiment, radius studies, the long scipy references, the n = 4 stand-in (its
#: unrolled Cholesky kernel takes the longest to compile), and the single tests listed in
#: tests/slow_tests.txt for their measured time (how they were chosen is said there).
SLOW_MODULES = {"test_sweep_engine.py", "test_paper_fig3.py", "test_radius.py",
                "test_differential.py"}
SLOW_LIST = Path(__file__).with_name("slow_tests.txt")


def slow_tests() -> set:
    """The node ids of tests/slow_tests.txt (comments and blank lines skipped)."""
    lines = (ln.strip() for ln in SLOW_LIST.read_text().splitlines())
    return {ln for ln in lines if ln and not ln.startswith("#")}


SLOW_TESTS = slow_tests() | {
    "tests/test_closed_loop.py::test_rk4_order_against_dop853",
    "tests/test_closed_loop.py::test_rk4_matches_dop853_over_5s",
    "tests/test_bounds_cli.py::test_sufficiency_smoke_margin_positive_converges",
}
SLOW_PARAMS = ("cft",)   # parametrised cases on the CFT stand-in


def pytest_collection_modifyitems(config, items):
    for item in items:
        base = item.nodeid.split("[", 1)[0]
        param = item.nodeid[len(base):]
        if (item.path.name in SLOW_MODULES or base in SLOW_TESTS or item.nodeid in SLOW_TESTS
                or any(s in param for s in SLOW_PARAMS)):
            item.add_marker(pytest.mark.slow)


# ------------------------------------------------------------------- parallel workers
#: Worker processes of pytest-xdist (``-n auto`` in pyproject.toml): one per core, at most
#: this many. The suite is bound by XLA compiles and Python tracing, about one core's work
#: at a time (CPU use of a serial run on 2 cores: 124 %, measured), so a second worker uses
#: the idle core. Each worker holds its own compiled programs: the largest resident size of
#: one process was 4.0-5.0 GB with 2 workers (6.2 GB serial), hence the cap.
#: JAXSYNC_TEST_WORKERS overrides it; ``-n 0`` runs in this process.
MAX_WORKERS = 4


def pytest_xdist_auto_num_workers(config):
    env = os.environ.get("JAXSYNC_TEST_WORKERS")
    if env:
        if not env.strip().isdigit():
            raise pytest.UsageError(f"JAXSYNC_TEST_WORKERS={env!r}: expected a number of "
                                    "workers (0 runs the tests in this process)")
        return int(env)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, min(MAX_WORKERS, cores or 1))

