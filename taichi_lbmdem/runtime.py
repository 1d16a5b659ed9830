"""Taichi initialisation: the one place that calls ``ti.init``.

Importing the package never initialises Taichi; the CLI (or a test fixture) calls :func:`init`
once, which fixes the architecture and the floating-point precision for the whole process.
Kernels then use ``float`` and ``tm.vec2``, which follow ``default_fp``.
"""

from __future__ import annotations

import enum
import logging
import os
from pathlib import Path

from .errors import ConfigError

log = logging.getLogger(__name__)

class Arch(str, enum.Enum):
    CPU = "cpu"
    GPU = "gpu"  # any GPU backend Taichi finds (CUDA, Vulkan, Metal)
    CUDA = "cuda"
    VULKAN = "vulkan"


_state: dict = {}


def init(arch: str = "cpu", fp: int = 32, threads: int | None = None, debug: bool = False,
         profile: bool = False, fast_compile: bool | None = None) -> None:
    """Initialise Taichi once for this process.

    arch: "cpu", "gpu", "cuda" or "vulkan". fp: 32 or 64 bits for all fields and kernels.
    threads: CPU worker threads (default: all cores). A second call with the same settings is a
    no-op; with different settings it is an error, since Taichi fields cannot change precision.
    profile: Taichi's kernel profiler, per offloaded task (benchmarks/coupled_stages.py).
    fast_compile: skip Taichi's own optimisation passes (default: TAICHI_LBMDEM_FAST_COMPILE,
    else off): its advanced and control-flow-graph IR passes. Kernels then compile faster (the
    sediment box's 10.2 -> 8.0 CPU-s) and step somewhat slower, with the same results bit for
    bit: the arithmetic is strict IEEE (no fast-math), so no optimiser may reorder it. For short
    runs, sweeps of short runs, and the test suite. (opt_level is set to 0 too, but Taichi 1.7's
    CPU back end runs LLVM's own pipeline whatever it is: measured, the same compile time at 0
    and 3.)
    TAICHI_LBMDEM_PARALLEL_MIN_WORK, when set, replaces :data:`PARALLEL_MIN_WORK` (the CPU loop
    schedule's threshold) for the Simulations built afterwards.
    """
    import taichi as ti

    try:
        arch_enum = Arch(arch)
    except ValueError:
        raise ConfigError(f"--arch {arch!r} is unknown; use one of: {', '.join(a.value for a in Arch)}") from None
    if fp not in (32, 64):
        raise ConfigError(f"--fp {fp} is unknown; use 32 or 64")
    threads = check_threads(threads)
    if fast_compile is None:
        fast_compile = fast_compile_requested()
    parallel_min_work = parallel_min_work_requested()
    wanted = (arch_enum, fp, threads, debug, profile, bool(fast_compile))
    if _state.get("settings") == wanted:
        return
    if "settings" in _state:
        names = ("arch", "fp", "threads", "debug", "profile", "fast_compile")
        differ = ", ".join(f"{name}={_plain(old)} (asked {_plain(new)})"
                           for name, old, new in zip(names, _state["settings"], wanted) if old != new)
        raise ConfigError(f"Taichi is already initialised with {differ}; start a new process for other settings")
    backend = {
        Arch.CPU: ti.cpu,
        Arch.GPU: ti.gpu,
        Arch.CUDA: ti.cuda,
        Arch.VULKAN: ti.vulkan,
    }[arch_enum]
    kwargs = dict(
        arch=backend,
        default_fp=ti.f32 if fp == 32 else ti.f64,
        default_ip=ti.i32,
        enable_fallback=False,  # a run asked for a GPU must not quietly run on the CPU
        debug=debug,
        log_level=ti.WARN,
        offline_cache=True,
        kernel_profiler=profile,
        # strict IEEE arithmetic: results do not depend on how hard the compiler optimises
        fast_math=False,
        opt_level=0 if fast_compile else 1,
    )
    if fast_compile:
        kwargs.update(advanced_optimization=False, cfg_optimization=False)
    if threads:
        kwargs["cpu_max_num_threads"] = threads
    try:
        ti.init(**kwargs)
    except Exception as exc:  # noqa: BLE001 (Taichi raises plain RuntimeError when a backend is missing)
        raise ConfigError(f"--arch {arch}: Taichi could not start this backend ({exc}); use --arch cpu") from None
    _memoise_source_positions()
    _memoise_kernel_sources()
    if parallel_min_work is not None:
        global PARALLEL_MIN_WORK
        PARALLEL_MIN_WORK = parallel_min_work
    _state["settings"] = wanted
    _state["arch_name"] = str(ti.lang.impl.current_cfg().arch).split(".")[-1]
    _bind_vector_types(ti.f32 if fp == 32 else ti.f64)


def _memoise_source_positions() -> None:
    """Make Taichi's front end format each source position once per process.

    Taichi 1.7 formats a source excerpt with a caret line (through ``textwrap``) for every AST
    node it transforms, for error messages and the IR's debug info; it does so again for every
    kernel instance and every inlined ``ti.func`` call, which in this package's kernels is a
    large share of the front end's time (a cold test suite is mostly compilation). The text
    depends only on the node's place in its source, so it is kept per place: the same strings,
    the same IR and offline-cache keys, and compile errors read as before."""
    try:
        from taichi.lang.ast import ast_transformer_utils

        context = ast_transformer_utils.ASTTransformerContext
        original = context.get_pos_info
    except (ImportError, AttributeError):  # another Taichi: compile as it does
        log.debug("Taichi's source positions are not memoised: no ASTTransformerContext.get_pos_info")
        return
    if getattr(original, "memoised", False):
        return
    texts: dict = {}

    def get_pos_info(self, node):
        source = self.__dict__.get("_source_key")
        if source is None:
            source = self.__dict__["_source_key"] = (self.file, self.func.func.__name__, self.lineno_offset,
                                                     self.indent, hash(tuple(self.src)))
        body = getattr(node, "body", None)
        key = (source, type(node), node.lineno, node.col_offset, getattr(node, "end_lineno", None),
               getattr(node, "end_col_offset", None), body[0].lineno if isinstance(body, list) and body else None)
        text = texts.get(key)
        if text is None:
            text = texts[key] = original(self, node)
        return text

    get_pos_info.memoised = True
    get_pos_info.original = original
    context.get_pos_info = get_pos_info


def _memoise_kernel_sources() -> None:
    """Make Taichi's front end read each kernel's and ``ti.func``'s source lines once per process.

    Taichi 1.7 reads a function's source through ``inspect.getsourcelines`` (which tokenizes
    the file's lines up to the function's end) every time it transforms it: for every kernel
    instance and every inlined call of a ``ti.func``, thousands of times per Simulation. A
    function's source lines are fixed by its code object, so they are kept per code object: the
    same lines, the same IR, the same offline-cache keys."""
    try:
        from taichi.lang import kernel_impl

        read_lines, read_file = kernel_impl.getsourcelines, kernel_impl.getsourcefile
    except (ImportError, AttributeError):  # another Taichi: read as it does
        log.debug("Taichi's kernel sources are not memoised: no kernel_impl.getsourcelines")
        return
    if getattr(read_lines, "memoised", False):
        return

    def memoised(read):
        texts: dict = {}

        def lookup(func):
            code = getattr(func, "__code__", None)
            if code is None:
                return read(func)
            if code not in texts:
                texts[code] = read(func)
            found = texts[code]
            return (list(found[0]), found[1]) if isinstance(found, tuple) else found

        lookup.memoised = True
        lookup.original = read
        return lookup

    kernel_impl.getsourcelines = memoised(read_lines)
    kernel_impl.getsourcefile = memoised(read_file)


def _plain(value):
    return value.value if isinstance(value, Arch) else value


#: The environment variable that asks for fast_compile (a subprocess inherits it).
FAST_COMPILE_VARIABLE = "TAICHI_LBMDEM_FAST_COMPILE"


def fast_compile_requested() -> bool:
    text = os.environ.get(FAST_COMPILE_VARIABLE, "").strip().lower()
    if text in ("", "0", "false", "no", "off"):
        return False
    if text in ("1", "true", "yes", "on"):
        return True
    raise ConfigError(f"{FAST_COMPILE_VARIABLE}={text!r} is not a switch; set it to 1 or 0, or unset it")


def fast_compile() -> bool:
    """Whether this process compiles without optimisation passes (see :func:`init`)."""
    return bool(_state["settings"][5]) if "settings" in _state else fast_compile_requested()


#: More CPU threads than this many per core only add scheduling: refused.
MAX_THREADS_PER_CORE = 4


def check_threads(threads: int | None) -> int | None:
    """The thread count asked for (``--threads``, else TAICHI_LBMDEM_THREADS), refused outside
    1 ... 4 x the cores; None: Taichi's default (all cores)."""
    source = "--threads"
    if threads is None and os.environ.get("TAICHI_LBMDEM_THREADS"):
        source, text = "TAICHI_LBMDEM_THREADS", os.environ["TAICHI_LBMDEM_THREADS"]
        try:
            threads = int(text)
        except ValueError:
            raise ConfigError(f"TAICHI_LBMDEM_THREADS={text!r} is not a whole number; "
                              "set it to a thread count or unset it") from None
    if threads is None:
        return None
    cores = os.cpu_count() or 1
    if threads < 1:
        raise ConfigError(f"{source} {threads} must be at least 1; leave it out to use all {cores} cores")
    if threads > MAX_THREADS_PER_CORE * cores:
        raise ConfigError(f"{source} {threads} is more than {MAX_THREADS_PER_CORE} x this machine's {cores} cores; "
                          f"use at most {MAX_THREADS_PER_CORE * cores} (leave it out to use all cores)")
    return int(threads)


def _bind_vector_types(real) -> None:
    """Give the float vector types the run's precision.

    Taichi builds ``taichi.math.vec2``... at import, with the pre-init default f32, and so would
    our ``vec9``; kernels that construct them would then compute in f32 in an fp64 run. The types
    are rebuilt in place so that every module holding a reference follows.
    """
    import taichi.math as tm

    from . import equilibrium

    for vector_type, n in ((tm.vec2, 2), (tm.vec3, 3), (tm.vec4, 4), (equilibrium.vec9, equilibrium.Q)):
        vector_type.__init__(n, real)


def is_initialised() -> bool:
    return "settings" in _state


def ensure_initialised() -> None:
    """Initialise with the defaults (cpu, fp32; TAICHI_LBMDEM_THREADS and
    TAICHI_LBMDEM_FAST_COMPILE as set) unless :func:`init` ran, and say so: a Simulation or a run
    started before ``taichi_lbmdem.init()`` fixes the process's precision at fp32."""
    if "settings" not in _state:
        log.warning(
            "Taichi was not initialised: taichi_lbmdem.init() with the defaults (arch='cpu', fp=32); "
            "call taichi_lbmdem.init(...) first to choose")
        init()


def precision() -> int:
    """32 or 64: the precision chosen at :func:`init`."""
    if "settings" not in _state:
        raise RuntimeError("taichi_lbmdem.init() must be called before building a simulation")
    return _state["settings"][1]


def arch_name() -> str:
    """The backend Taichi runs on (x64, cuda, ...)."""
    return _state.get("arch_name", "uninitialised")


def arch_option() -> str:
    """The --arch value Taichi was initialised with (cpu, gpu, ...)."""
    return _state["settings"][0].value


#: The smallest loop, in interior-node updates, that runs in parallel on a CPU. Taichi hands every
#: parallel loop of a kernel to its thread pool as a task of its own, and on this project's
#: 2-core machine the hand-off costs about 90 us whatever the loop's size (0.3 us serialised),
#: the time of 5,000-10,000 interior node updates; a coupled step has up to eight such loops.
#: Measured there (benchmarks/loop_schedule.py, 2 threads, f32), every loop serial beat every
#: loop parallel in the sediment box (81^2, 1.7x), the porous channel (350 x 100, 1.5x) and
#: channels of 256^2 (1.6x) and 512^2 (1.1x). On a machine whose threads scale better the
#: break-even is lower: the script measures it; set this (or TAICHI_LBMDEM_PARALLEL_MIN_WORK, read
#: by :func:`init`) before building a Simulation.
PARALLEL_MIN_WORK = 300_000
#: The environment variable that sets PARALLEL_MIN_WORK at :func:`init` (a subprocess inherits it).
PARALLEL_MIN_WORK_VARIABLE = "TAICHI_LBMDEM_PARALLEL_MIN_WORK"


def parallel_min_work_requested() -> float | None:
    """TAICHI_LBMDEM_PARALLEL_MIN_WORK as a threshold (a number >= 0; ``inf``: every CPU loop
    serial), or None when it is unset."""
    text = os.environ.get(PARALLEL_MIN_WORK_VARIABLE, "").strip()
    if not text:
        return None
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value >= 0.0:  # also NaN
        raise ConfigError(f"{PARALLEL_MIN_WORK_VARIABLE}={text!r} is not a loop size; set it to a number of "
                          "node updates >= 0 (0: every loop parallel, inf: every loop serial), or unset it")
    return value


def parallel_pays(work: float) -> bool:
    """Whether a loop of ``work`` interior-node updates' worth of work runs in parallel: always on
    a GPU; on a CPU with more than one thread and at least :data:`PARALLEL_MIN_WORK`. A loop whose
    iterations are independent gives the same results bit for bit either way."""
    import taichi as ti

    config = ti.lang.impl.current_cfg()
    if config.arch not in (ti.x64, ti.arm64):
        return True
    return config.cpu_max_num_threads > 1 and work >= PARALLEL_MIN_WORK


def numpy_float():
    import numpy as np

    return np.float32 if precision() == 32 else np.float64


#: Thread pools other libraries start in every process unless told otherwise.
LIBRARY_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")


def worker_env(threads: int = 1) -> dict:
    """The environment for a worker subprocess: this checkout first on the import path, and one
    BLAS / OpenMP thread (a starved host cannot create one pool per worker: OpenBLAS then fails
    with "pthread_create failed") and ``threads`` Taichi threads."""
    root = str(Path(__file__).resolve().parents[1])
    path = os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")]))
    return {**os.environ, **dict.fromkeys(LIBRARY_THREAD_VARIABLES, "1"), "PYTHONPATH": path,
            "TAICHI_LBMDEM_THREADS": str(int(threads))}
