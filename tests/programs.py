"""What the suite compiles (a pytest plugin, loaded by conftest.py).

Every XLA program a test builds is recorded with its name, its argument shapes, its
compile time and whether the persistent cache had it. The end of a run prints the tests
that spent most on compiling, the names one process compiled more than once with the same
argument shapes (another program of that name, or a value baked in as a constant where
it could be an argument), and
how many distinct costly programs there were: those that took >= 1 s to compile or came
from the persistent cache, which keeps only such (``jaxenv``'s threshold), told apart by
the persistent cache's key (what the program computes, not its name and shapes).

With ``--modules-entered`` it also records which of absynth's modules each test ran a
function of, and fails when one with functions was never entered: how ``pytest -m quick
--modules-entered`` shows that the quick tier covers every module.

A run of the README's command (every file, everything but the slow tier) fails when it
builds more distinct costly programs than ``tests/programs.txt`` allows: each costs a
cold machine 10-20 s (issue 36), so a change that adds one says so by raising the budget.
"""

import ast
import hashlib
import json
import logging
import os
import shutil
import sys
import threading
from collections import Counter, defaultdict
from pathlib import Path

import jax.monitoring
import pytest

import absynth

BUDGET = Path(__file__).with_name("programs.txt")  # for the README's command
COSTLY_S = 1.0  # jaxenv.enable_compilation_cache's jax_persistent_cache_min_compile_time_secs
REPEAT_S = 0.25  # a repeat cheaper than this is not reported
_COMPILE = "/jax/core/compile/backend_compile_duration"
_HIT = "/jax/compilation_cache/cache_hits"
_CACHE_LOOKUPS = ("PERSISTENT COMPILATION CACHE MISS for ", "Persistent compilation cache hit for ")

PACKAGE = Path(absynth.__file__).parent
_entered = set()  # co_filenames of absynth functions run in this test

_now = {"test": "(collection)", "key": None, "name": None, "hit": False, "cache_key": None}
_records = []  # one dict per backend compile


class _JaxLog(logging.Handler):
    """Reads one of JAX's DEBUG log lines (``read``); its warnings are still seen as they
    would be without us."""

    logger = ""

    def emit(self, record):
        if record.levelno >= logging.WARNING:
            logging.getLogger("jax").handle(record)
        self.read(record.getMessage())

    def read(self, message):
        raise NotImplementedError


class _Compiling(_JaxLog):
    """pxla's 'Compiling NAME with global shapes and types [...]' (DEBUG): the program's key."""

    logger = "jax._src.interpreters.pxla"

    def read(self, message):
        if message.startswith("Compiling ") and " with global shapes and types " in message:
            name, rest = message[len("Compiling ") :].split(" with global shapes and types ", 1)
            shapes = rest.split(". Argument mapping", 1)[0]
            _now["name"] = name
            _now["key"] = hashlib.sha1(f"{name} {shapes}".encode()).hexdigest()[:12]


class _CacheKey(_JaxLog):
    """compiler's 'PERSISTENT COMPILATION CACHE MISS for NAME with key K' (or its hit):
    the persistent cache's key, a hash of the program itself (its IR without locations,
    the devices, the compile options). Two programs of one name and argument shapes that
    compute different things (two lambdas, a value baked in) have different keys."""

    logger = "jax._src.compiler"

    def read(self, message):
        if message.startswith(_CACHE_LOOKUPS) and " with key " in message:
            _now["cache_key"] = message.rsplit(" with key ", 1)[1].strip("'\"")


def _on_event(event, **_kwargs):
    if event == _HIT:
        _now["hit"] = True


def _on_duration(event, seconds, **kwargs):
    if event != _COMPILE:
        return
    name = kwargs.get("fun_name", "?")
    key = _now["key"] if _now["name"] == name else hashlib.sha1(name.encode()).hexdigest()[:12]
    _records.append(
        dict(
            test=_now["test"],
            name=name,
            key=key,
            program=_now["cache_key"] or key,
            seconds=round(seconds, 3),
            hit=_now["hit"],
        )
    )
    _now.update(key=None, name=None, hit=False, cache_key=None)


def _ledger_dir(config) -> Path:
    """This run's folder: the controller names it, its xdist workers inherit the name."""
    where = os.environ.get("ABSYNTH_PROGRAMS_DIR")
    if where is None:  # the controller, or the one process
        where = str(Path(config.rootpath) / ".pytest_cache" / "absynth-programs" / str(os.getpid()))
        os.environ["ABSYNTH_PROGRAMS_DIR"] = where
    return Path(where)


def pytest_configure(config):
    for handler in (_Compiling(), _CacheKey()):
        logger = logging.getLogger(handler.logger)
        logger.setLevel(logging.DEBUG)
        logger.propagate = False
        logger.addHandler(handler)
    jax.monitoring.register_event_listener(_on_event)
    jax.monitoring.register_event_duration_secs_listener(_on_duration)
    if config.getoption("--modules-entered"):  # from here: collection's imports count too
        sys.settrace(_tracer)
        threading.settrace(_tracer)
    if not hasattr(config, "workerinput"):  # the controller (or the one process): its own
        os.environ.pop("ABSYNTH_PROGRAMS_DIR", None)  # folder (not a pytest run's around it)
        _ledger_dir(config).mkdir(parents=True, exist_ok=True)


def pytest_addoption(parser):
    parser.addoption(
        "--modules-entered",
        action="store_true",
        help="record the absynth modules each test runs a function of; fail if one with "
        "functions is never entered (tests/programs.py)",
    )


def _tracer(frame, event, arg):  # called once per Python call: no line tracing
    code = frame.f_code
    if code.co_name != "<module>" and code.co_filename.startswith(str(PACKAGE)):
        _entered.add(code.co_filename)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _now["test"] = item.nodeid
    if item.config.getoption("--modules-entered"):  # (a test may have reset it)
        sys.settrace(_tracer)
        threading.settrace(_tracer)
    yield


def modules_with_functions() -> set[str]:
    """absynth's modules that define a function or method (a module of constants has none)."""
    out = set()
    for path in PACKAGE.rglob("*.py"):
        tree = ast.parse(path.read_text())
        if any(isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) for n in ast.walk(tree)):
            out.add(str(path.relative_to(PACKAGE.parent)))
    return out


def _whole_suite(config) -> bool:
    """Run as the README says: every test file, no selection but pyproject's own."""
    o = config.option
    chosen = [a for a in config.args if Path(a).resolve() != Path(config.rootpath, "tests")]
    default_tier = o.markexpr in ("", "not slow")
    return not (chosen or o.keyword or not default_tier or o.lf or o.failedfirst or o.maxfail)


def _summary(records):
    # Distinct by what the program computes (the persistent cache's key, where the cache
    # is on; else by name and argument shapes, which merges programs that share both).
    costly = {
        r.get("program", r["key"]): r["name"]
        for r in records
        if r["hit"] or r["seconds"] >= COSTLY_S
    }
    per_test = defaultdict(float)
    for r in records:
        per_test[r["test"]] += r["seconds"]
    # (eager primitives such as iota recompile per static parameter, which the key lacks)
    again = Counter((r["process"], r["key"]) for r in records if r["seconds"] >= REPEAT_S)
    repeated = Counter()
    for (_, key), n in again.items():
        if n > 1:
            repeated[key] += n - 1
    names = {r["key"]: r["name"] for r in records}
    return costly, per_test, repeated, names


def pytest_sessionfinish(session, exitstatus):
    config = session.config
    where = _ledger_dir(config)
    process = getattr(config, "workerinput", {}).get("workerid", "main")
    for r in _records:
        r["process"] = process
    where.mkdir(parents=True, exist_ok=True)
    (where / f"{process}.json").write_text(json.dumps(_records))
    rel = sorted(str(Path(f).relative_to(PACKAGE.parent)) for f in _entered)
    (where / f"{process}.entered").write_text("\n".join(rel))
    if hasattr(config, "workerinput"):
        return
    records = [r for f in sorted(where.glob("*.json")) for r in json.loads(f.read_text())]
    entered = {m for f in where.glob("*.entered") for m in f.read_text().split()}
    if os.environ.get("ABSYNTH_PROGRAMS_KEEP") != "1":  # (=1 keeps every record, to read)
        shutil.rmtree(where, ignore_errors=True)
    costly, per_test, repeated, names = _summary(records)
    seconds = sum(r["seconds"] for r in records if not r["hit"])
    lines = [
        f"{len(records)} XLA compiles ({sum(r['hit'] for r in records)} from the persistent "
        f"cache), {seconds:.0f} s compiling; {len(costly)} distinct costly programs "
        f"(>= {COSTLY_S:g} s or cached)",
        "most compile time, by test (where a shared fixture compiles, its first user):",
    ]
    for test, s in sorted(per_test.items(), key=lambda kv: -kv[1])[:15]:
        lines.append(f"  {s:7.1f} s  {test}")
    if repeated:
        lines.append(
            f"compiled again in one process under the same name and shapes (>= {REPEAT_S:g} s):"
        )
        for key, n in repeated.most_common(10):
            lines.append(f"  {n:3d} x  {names[key]}")
    if config.getoption("--modules-entered"):
        never = sorted(modules_with_functions() - entered)
        lines.append(f"modules entered: {len(entered)}; with functions but never entered: {never}")
        if never:
            session.exitstatus = pytest.ExitCode.TESTS_FAILED
    budget = read_budget()
    if _whole_suite(config) and budget is not None and len(costly) > budget:
        lines.append(
            f"FAILED: the suite builds {len(costly)} distinct costly programs, over the "
            f"{budget} that {BUDGET.name} allows. Share a compiled program (values as "
            "arguments, one shape) or raise the budget there and say why in the commit."
        )
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
    config._absynth_programs = lines


def read_budget() -> int | None:
    if not BUDGET.is_file():
        return None
    for line in BUDGET.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            return int(line)
    return None


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    lines = getattr(config, "_absynth_programs", None)
    if lines and os.environ.get("ABSYNTH_PROGRAMS", "1") != "0":
        terminalreporter.section("compiled programs")
        for line in lines:
            terminalreporter.write_line(line)
